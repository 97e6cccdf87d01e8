"""The MuJoCo MorphoGear behind the :class:`mav_sim_stub.fc.vehicle.Vehicle` seam.

:class:`MujocoVehicle` owns one ``MjModel``/``MjData`` built from params, applies rotor
throttles and servo goals, steps in whole physics steps and reports truth state in NED/FRD.
It starts from a :class:`StartPose`: standing on the ground (walking), legs in the landing-gear
pose on the ground, or airborne at a height (flight tests).

Faults are typed: a bad goal or throttle raises :class:`VehicleInputError` with the reason; a
NaN or a blown-up state raises :class:`SimulationDiverged` (the caller ends its trial with that
reason). Nothing is clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from foundation.errors import MorphoGearError
from foundation.params import LEG_JOINTS, RobotParams
from foundation.rates import Rates, ratio
from mav_sim_stub.fc.vehicle import VehicleState
from modes.walk.kinematics import LegKinematics

from .frames import flip_quat, flip_vec, quat_to_mat, yaw_quat_nwu
from .model import build_mjcf
from .scene import Scene
from .servo import JointErrors, servo_gains
from .terrain import Terrain

MAX_SPEED_M_S = 50.0          # anything faster than this is a blown-up simulation
MAX_RATE_RAD_S = 200.0
GROUND_CLEARANCE_M = 0.0005   # spawn gap under the lowest foot
_WARN_POS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_WARN_VEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_WARN_ACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


class VehicleInputError(MorphoGearError, ValueError):
    """A goal or throttle the vehicle refuses (wrong shape, not finite, out of range)."""


class SimulationDiverged(MorphoGearError, RuntimeError):
    """The physics produced NaN, infinite or absurd values; ``reason`` says which."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class StartPose:
    """Where the world starts. Angles in radians (kinematic convention), positions NED."""

    legs_rad: np.ndarray
    grippers_rad: np.ndarray
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    on_ground: bool = True
    altitude_m: float = 0.0           # body origin above ground when not on_ground
    label: str = "custom"

    @classmethod
    def standing(cls, robot: RobotParams, theta1_init_rad: float, **kw) -> StartPose:
        """On the ground in the gait's standing pose (tibias vertical)."""
        q = LegKinematics.from_params(robot).standing_joints(theta1_init_rad)
        return cls(legs_rad=q, grippers_rad=np.full(4, robot.gripper.closed_rad), label="standing", **kw)

    @classmethod
    def landing_gear(cls, robot: RobotParams, on_ground: bool = True, **kw) -> StartPose:
        """Landing-gear pose: femurs level, tibias vertical (the widest stance), grippers open."""
        q = LegKinematics.from_params(robot).standing_joints(0.0)
        return cls(legs_rad=q, grippers_rad=np.full(4, robot.gripper.open_rad), on_ground=on_ground,
                   label="landing_gear", **kw)


@dataclass
class _Index:
    servo_q: np.ndarray = field(default_factory=lambda: np.zeros((4, 3), int))
    servo_v: np.ndarray = field(default_factory=lambda: np.zeros((4, 3), int))
    play_q: np.ndarray | None = None
    finger_q: np.ndarray = field(default_factory=lambda: np.zeros((4, 2), int))
    servo_act: np.ndarray = field(default_factory=lambda: np.zeros((4, 3), int))
    finger_act: np.ndarray = field(default_factory=lambda: np.zeros((4, 2), int))
    rotor_act: np.ndarray = field(default_factory=lambda: np.zeros(6, int))
    rotor_state: np.ndarray = field(default_factory=lambda: np.zeros(6, int))
    foot_geom: np.ndarray = field(default_factory=lambda: np.zeros(4, int))
    finger_geom: np.ndarray = field(default_factory=lambda: np.zeros((4, 2), int))
    object_body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    object_geom: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    object_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    ground_geoms: np.ndarray = field(default_factory=lambda: np.zeros(1, int))
    foot_site: np.ndarray = field(default_factory=lambda: np.zeros(4, int))
    base_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    ground_geom: int = 0
    base_body: int = 1


class MujocoVehicle:
    """MuJoCo world implementing the Vehicle protocol (NED world, FRD body at the seam)."""

    def __init__(self, robot: RobotParams, start: StartPose, *, rates: Rates | None = None,
                 terrain: Terrain | None = None, errors: JointErrors | None = None,
                 play_seed: int | None = None, live_grippers: bool = True, scene: Scene | None = None):
        """Build the model from params and place the robot.

        Args:
            robot: validated params.
            start: initial pose (see :class:`StartPose`).
            rates: declared rates (physics step = 1 / physics_hz).
            terrain: ground, plane by default.
            errors: calibration zero offsets and backlash play (None = a perfect robot).
            play_seed: where in its play each link starts (uniform, seeded); None = centred.
            live_grippers: False welds the fingers at the start pose's gripper angles (8 DoF
                fewer, ~17 % faster physics; for walking runs). A goal that would move a welded
                gripper then raises VehicleInputError.
            scene: the ground and loose objects (:mod:`.scene`); its terrain replaces
                ``terrain`` (give one or the other).

        Raises:
            VehicleInputError: a start pose with bad shapes or joint angles.
            ValueError: both a terrain and a scene.
        """
        if scene is not None and terrain is not None:
            raise ValueError("give the terrain or a scene (which has its terrain), not both")
        self.robot = robot
        self.rates = rates or Rates.checked()
        self.scene = scene or Scene(terrain=terrain or Terrain())
        self.terrain = self.scene.terrain
        self._ratio = robot.gripper.finger_ratio
        self.errors = errors or JointErrors.none(len(robot.legs))
        self.kin = LegKinematics.from_params(robot)
        self.gains = servo_gains(robot, self.errors)
        self.rotor_count = robot.rotors.count
        self._welded = None if live_grippers else np.asarray(start.grippers_rad, dtype=float).copy()
        self.spec = build_mjcf(robot, timestep_s=self.rates.physics_dt_s, terrain=self.terrain,
                               errors=self.errors, gains=self.gains, welded_grippers_rad=self._welded,
                               objects=self.scene.objects)
        self.model = mujoco.MjModel.from_xml_string(self.spec.xml)
        self.terrain.fill_model(self.model)
        self.data = mujoco.MjData(self.model)
        self._ix = self._index()
        self._offset = np.asarray(self.errors.zero_offset_rad, dtype=float).copy()
        # the servos' position limits in the goal convention: the joint limits, moved by -c when
        # the controller drives through a calibration c (its driver derives the limits through
        # the calibrated servo map); (4, 3) rad
        self.goal_limit_shift_rad = np.zeros((len(robot.legs), 3))
        self._grip_lo = min(robot.gripper.open_rad, robot.gripper.closed_rad)
        self._grip_hi = max(robot.gripper.open_rad, robot.gripper.closed_rad)
        self._servo_act_flat = self._ix.servo_act.ravel()
        self._finger_act_flat = self._ix.finger_act.ravel() if self.spec.live_grippers else None
        self._torque_on = True
        self._last_time = 0.0
        self._nsteps: dict[float, int] = {}
        self._patchy = self.terrain.patchy
        self._foot_tiles: tuple | None = None       # the grip tiles the feet's friction was set for
        self._thrust_at: float | None = None          # the simulated time rotor_thrust_n was read at
        self._thrust = np.zeros(0)
        if self._patchy:
            # the feet outrank the ground (priority 1), so their friction, set from the point
            # under each before every step, decides their contacts with it
            self.model.geom_priority[self._ix.foot_geom] = 2
        self._place(start, play_seed)

    # ---- construction -----------------------------------------------------------------------

    def _index(self) -> _Index:
        m = self.model
        ix = _Index()
        has_play = self.spec.backlash
        if has_play:
            ix.play_q = np.full((4, 3), -1)
        for li, leg in enumerate(self.robot.legs):
            for j, joint in enumerate(LEG_JOINTS):
                jn = m.joint(f"{leg.name}_{joint}")
                ix.servo_q[li, j] = jn.qposadr[0]
                ix.servo_v[li, j] = jn.dofadr[0]
                ix.servo_act[li, j] = m.actuator(f"{leg.name}_{joint}").id
                if has_play and self.errors.play_rad[li, j] > 0:
                    ix.play_q[li, j] = m.joint(f"{leg.name}_{joint}_play").qposadr[0]
            for k, side in enumerate(("a", "b") if self.spec.live_grippers else ()):
                ix.finger_q[li, k] = m.joint(f"{leg.name}_finger_{side}").qposadr[0]
                ix.finger_act[li, k] = m.actuator(f"{leg.name}_finger_{side}").id
            ix.foot_geom[li] = m.geom(f"{leg.name}_foot").id
            ix.finger_geom[li] = [m.geom(f"{leg.name}_finger_{side}").id for side in ("a", "b")]
            ix.foot_site[li] = m.site(f"{leg.name}_foot").id
        ix.rotor_act = np.array([m.actuator(f"rotor{i + 1}").id for i in range(self.rotor_count)])
        ix.rotor_state = m.actuator_actadr[ix.rotor_act]
        ix.base_body = m.body("base").id
        ix.base_geoms = np.flatnonzero(m.geom_bodyid == ix.base_body)
        ix.ground_geom = m.geom("ground").id
        ix.ground_geoms = np.array([m.geom(g).id for g in self.terrain.ground_geom_names()])
        ix.object_body = np.array([m.body(f"obj_{o.name}").id for o in self.scene.objects], dtype=int)
        ix.object_geom = np.array([m.geom(f"obj_{o.name}").id for o in self.scene.objects], dtype=int)
        ix.object_qpos = np.array([m.joint(f"obj_{o.name}").qposadr[0] for o in self.scene.objects], dtype=int)
        self._is_ground = np.zeros(m.ngeom, bool)
        self._is_ground[ix.ground_geoms] = True
        self._object_of_geom = np.full(m.ngeom, -1)
        self._object_of_geom[ix.object_geom] = np.arange(len(ix.object_geom))
        self._finger_leg = np.full(m.ngeom, -1)
        self._finger_leg[ix.finger_geom.ravel()] = np.repeat(np.arange(4), 2)
        self._imu_flu = flip_vec(self.robot.body.imu_position_m)
        self._imu_flu_t = tuple(float(v) for v in self._imu_flu)
        self._gravity = np.asarray(m.opt.gravity, dtype=float).copy()
        self._is_foot = np.zeros(m.ngeom, bool)
        self._is_foot[ix.foot_geom] = True
        self._foot_leg = np.full(m.ngeom, -1)
        self._foot_leg[ix.foot_geom] = np.arange(4)
        self._is_base = np.zeros(m.ngeom, bool)
        self._is_base[ix.base_geoms] = True
        return ix

    def _place(self, start: StartPose, play_seed: int | None) -> None:
        legs, grips = self._check_goals(start.legs_rad, start.grippers_rad)
        m, d, ix = self.model, self.data, self._ix
        mujoco.mj_resetData(m, d)
        phys = legs + self._offset
        d.qpos[ix.servo_q] = phys
        if ix.play_q is not None:
            half = 0.5 * np.asarray(self.errors.play_rad)
            play0 = np.zeros((4, 3))
            if play_seed is not None:
                rng = np.random.default_rng(np.random.SeedSequence([int(play_seed), 0xB1A5]))
                play0 = rng.uniform(-half, half)
            has = ix.play_q >= 0
            d.qpos[ix.play_q[has]] = play0[has]
            phys = phys + np.where(has, play0, 0.0)
        d.qpos[ix.finger_q] = self._finger_angles(grips)
        d.qpos[3:7] = yaw_quat_nwu(start.yaw_rad)
        feet_frd = self.kin.fk(phys)
        if start.on_ground:
            nwu = np.array([start.north_m, -start.east_m])
            ground = self._ground_under(nwu, start.yaw_rad, feet_frd)
            height = float(np.max(feet_frd[:, 2])) + ground + GROUND_CLEARANCE_M
        else:
            if not (math.isfinite(start.altitude_m) and start.altitude_m > np.max(feet_frd[:, 2])):
                raise VehicleInputError(f"airborne start at {start.altitude_m} m would put the feet "
                                        f"below ground (they hang {np.max(feet_frd[:, 2]):.3f} m below the body)")
            height = start.altitude_m + self._ground_under(np.array([start.north_m, -start.east_m]),
                                                           start.yaw_rad, feet_frd)
        d.qpos[0:3] = [start.north_m, -start.east_m, height]
        d.ctrl[ix.servo_act] = legs + self._offset
        if self.spec.live_grippers:
            d.ctrl[ix.finger_act] = self._finger_angles(grips)
        d.ctrl[ix.rotor_act] = 0.0
        mujoco.mj_forward(m, d)

    def _ground_under(self, xy_nwu: np.ndarray, yaw_rad: float, feet_frd: np.ndarray) -> float:
        if self.terrain.kind == "plane" and not self.terrain.blocks:
            return 0.0
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        hs = []
        for f in feet_frd:
            n = xy_nwu[0] + c * f[0] - s * f[1]
            e = -xy_nwu[1] + s * f[0] + c * f[1]
            hs.append(self.terrain.height_at_m(n, -e))
        return max(hs)

    def _finger_angles(self, grips: np.ndarray) -> np.ndarray:
        # Each finger's joint turns ratio x the gripper servo's angle from open (the linkage).
        turned = self._ratio * (grips - self.robot.gripper.open_rad)
        return np.stack([turned, turned], axis=-1)

    # ---- Vehicle protocol -------------------------------------------------------------------

    def set_motor_throttle(self, throttle: np.ndarray) -> None:
        """Per-rotor demand 0..1 (rotor order of params). Raises VehicleInputError otherwise."""
        t = np.asarray(throttle, dtype=float)
        if t.shape != (self.rotor_count,):
            raise VehicleInputError(f"expected {self.rotor_count} throttles, got shape {t.shape}")
        if not all(0.0 <= x <= 1.0 for x in t.tolist()):      # NaN fails both: a handful of floats
            raise VehicleInputError(f"throttles must be finite and within 0..1, got {t.tolist()}")
        self.data.ctrl[self._ix.rotor_act] = t

    def rotor_thrust_n(self) -> np.ndarray:
        """Thrust of each rotor after the motor lag (N). The rotors' state changes only with a
        physics step, so the array is the same object until the next one, and read-only (the
        FC's battery and an experiment's energy meter both ask for it every FC step)."""
        t = self.data.time
        if self._thrust_at != t:
            thrust = self.data.act[self._ix.rotor_state] * self.robot.rotors.max_thrust_n
            thrust.setflags(write=False)
            self._thrust, self._thrust_at = thrust, t
        return self._thrust

    def _check_goals(self, legs_rad, grippers_rad) -> tuple[np.ndarray, np.ndarray]:
        legs = np.asarray(legs_rad, dtype=float)
        grips = np.asarray(grippers_rad, dtype=float)
        if legs.shape != (4, 3) or grips.shape != (4,):
            raise VehicleInputError(f"expected legs (4, 3) and grippers (4,), got {legs.shape} and {grips.shape}")
        lo = self.kin.lower_rad + self.goal_limit_shift_rad
        hi = self.kin.upper_rad + self.goal_limit_shift_rad
        # One pass: NaN fails both comparisons, so it lands in the slow path below.
        if ((legs >= lo - 1e-9) & (legs <= hi + 1e-9)).all() and \
                ((grips >= self._grip_lo - 1e-9) & (grips <= self._grip_hi + 1e-9)).all():
            return legs, grips
        if not (np.all(np.isfinite(legs)) and np.all(np.isfinite(grips))):
            raise VehicleInputError("joint goals must be finite")
        over = (legs < lo - 1e-9) | (legs > hi + 1e-9)
        if np.any(over):
            li, j = (int(v) for v in np.argwhere(over)[0])
            raise VehicleInputError(
                f"{self.robot.legs[li].name}.{LEG_JOINTS[j]} goal {math.degrees(legs[li, j]):.2f} deg is "
                f"outside [{math.degrees(lo[li, j]):.1f}, {math.degrees(hi[li, j]):.1f}] deg")
        raise VehicleInputError(f"gripper goals {np.degrees(grips).round(2).tolist()} deg outside "
                                f"[{math.degrees(self._grip_lo):.1f}, {math.degrees(self._grip_hi):.1f}] deg")

    def set_joint_targets(self, legs_rad: np.ndarray, grippers_rad: np.ndarray) -> None:
        """Servo goals (kinematic convention). The physical joint settles at goal + zero offset.

        Raises:
            VehicleInputError: wrong shape, not finite, or outside the joint / gripper limits.
        """
        legs, grips = self._check_goals(legs_rad, grippers_rad)
        ctrl = self.data.ctrl
        if self._finger_act_flat is None:
            if np.any(np.abs(grips - self._welded) > 1e-9):
                raise VehicleInputError(f"grippers are welded at {np.degrees(self._welded).round(1).tolist()} deg "
                                        "in this world (live_grippers=False); cannot move them")
        else:
            ctrl[self._finger_act_flat] = np.repeat(self._ratio * (grips - self.robot.gripper.open_rad), 2)
        ctrl[self._servo_act_flat] = (legs + self._offset).ravel()

    def joint_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """What the servos' encoders report, in the (miscalibrated) joint convention (rad); a
        gripper's angle is its two fingers' mean through the linkage."""
        d, ix = self.data, self._ix
        legs = d.qpos[ix.servo_q] - self._offset
        if not self.spec.live_grippers:
            return legs, self._welded.copy()
        grips = self.robot.gripper.open_rad + d.qpos[ix.finger_q].mean(axis=1) / self._ratio
        return legs, grips

    def joint_loads(self) -> tuple[np.ndarray, np.ndarray]:
        """What the servos' load (P1) / current (P2) registers read, as a signed fraction of the
        stall torque: legs (4, 3), grippers (4,) (0 when welded). The actuator force is the
        servo's output torque, limited at the stall torque, so a servo holding up the body reads
        its share of the weight, a free one nearly nothing; a gripper servo's torque is its two
        fingers' through the linkage (``ratio * (a + b)``), so squeezing at stall reads 1."""
        f = self.data.actuator_force
        legs = f[self._ix.servo_act] / self.gains.stall_nm
        if not self.spec.live_grippers:
            return legs, np.zeros(len(self.robot.legs))
        grips = self._ratio * f[self._ix.finger_act].sum(axis=1) / self.gains.gripper_stall_nm
        return legs, grips

    def set_torque(self, enabled: bool) -> None:
        """Servo torque on or off for all 16 servos (off: the joints are only back-driven gears)."""
        m, ix = self.model, self._ix
        acts = ix.servo_act.ravel()
        if self.spec.live_grippers:
            acts = np.concatenate([acts, ix.finger_act.ravel()])
        if not hasattr(self, "_forcerange_on"):
            self._forcerange_on = m.actuator_forcerange[acts].copy()
        m.actuator_forcerange[acts] = self._forcerange_on if enabled else 0.0
        self._torque_on = bool(enabled)

    @property
    def torque_enabled(self) -> bool:
        return self._torque_on

    def step(self, dt_s: float) -> None:
        """Advance by dt_s, a whole number of physics steps.

        Raises:
            ValueError: dt_s is not a whole number of physics steps.
            SimulationDiverged: NaN / infinite state or absurd speeds after the step.
        """
        n = self._nsteps.get(dt_s)
        if n is None:
            if not (isinstance(dt_s, (int, float)) and dt_s > 0):
                raise ValueError(f"step dt must be positive, got {dt_s!r}")
            n = ratio(self.rates.physics_hz, 1.0 / dt_s, "physics", "step")
            self._nsteps[dt_s] = n
        if self._patchy:
            # a foot's grip changes only where it crosses onto another tile of the patch field
            xy = self.data.site_xpos[self._ix.foot_site, :2]
            tiles = self.terrain.patch_tiles(xy)
            if tiles != self._foot_tiles:
                self.model.geom_friction[self._ix.foot_geom, 0] = self.terrain.friction_at(xy)
                self._foot_tiles = tiles
        mujoco.mj_step(self.model, self.data, n)
        self._check_health()

    def _check_health(self) -> None:
        d = self.data
        # MuJoCo resets the data (and warns) when it meets a NaN / huge value: treat as fatal.
        counts = d.warning.number
        if counts[_WARN_POS] or counts[_WARN_VEL] or counts[_WARN_ACC]:
            what = ("position" if counts[_WARN_POS] else "velocity" if counts[_WARN_VEL] else "acceleration")
            raise SimulationDiverged(f"non-finite or huge {what} (MuJoCo reset the simulation; "
                                     f"physics unstable) near t = {self._last_time:.4f} s")
        vx, vy, vz, wx, wy, wz = d.qvel[0:6].tolist()     # floats: numpy scalars cost more per use
        v2 = vx * vx + vy * vy + vz * vz
        w2 = wx * wx + wy * wy + wz * wz
        if not (v2 <= MAX_SPEED_M_S ** 2 and w2 <= MAX_RATE_RAD_S ** 2):   # also catches NaN
            if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                raise SimulationDiverged(f"non-finite state at t = {d.time:.4f} s")
            raise SimulationDiverged(f"body speed {math.sqrt(v2):.1f} m/s, rate {math.sqrt(w2):.1f} rad/s "
                                     f"at t = {d.time:.4f} s: blown up")
        self._last_time = float(d.time)

    def state(self) -> VehicleState:
        """Truth state in NED / FRD (see :class:`mav_sim_stub.fc.vehicle.VehicleState`)."""
        d = self.data
        feet, body = self.contacts()
        return VehicleState(
            time_s=float(d.time),
            position_ned_m=flip_vec(d.qpos[0:3]),
            velocity_ned_m_s=flip_vec(d.qvel[0:3]),
            quaternion_wxyz=flip_quat(d.qpos[3:7]),
            angular_velocity_frd_rad_s=flip_vec(d.qvel[3:6]),
            specific_force_frd_m_s2=flip_vec(self._specific_force_flu()),
            feet_in_contact=tuple(feet.tolist()),
            body_in_contact=body,
        )

    def _specific_force_flu(self) -> np.ndarray:
        # Accelerometer truth at the IMU site from the free joint's accelerations (no MuJoCo
        # sensor, which would cost an extra pass every step): world linear acceleration of the
        # origin rotated into the body, plus the lever-arm terms, minus gravity. Written out on
        # floats: numpy's cross and a 3x3 product cost more than the arithmetic at this size
        # (the FC stub asks for it 400 times a second).
        d = self.data
        qw, qx, qy, qz = d.qpos[3:7].tolist()
        wx, wy, wz, = d.qvel[3:6].tolist()
        bx, by, bz = d.qacc[3:6].tolist()
        ax, ay, az = (d.qacc[0:3] - self._gravity).tolist()
        rx, ry, rz = self._imu_flu_t
        # R.T @ a, R the rotation of the unit quaternion (body -> world)
        fx = (1 - 2 * (qy * qy + qz * qz)) * ax + 2 * (qx * qy + qw * qz) * ay + 2 * (qx * qz - qw * qy) * az
        fy = 2 * (qx * qy - qw * qz) * ax + (1 - 2 * (qx * qx + qz * qz)) * ay + 2 * (qy * qz + qw * qx) * az
        fz = 2 * (qx * qz + qw * qy) * ax + 2 * (qy * qz - qw * qx) * ay + (1 - 2 * (qx * qx + qy * qy)) * az
        # alpha x r + w x (w x r)
        cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        return np.array([fx + (by * rz - bz * ry) + (wy * cz - wz * cy),
                         fy + (bz * rx - bx * rz) + (wz * cx - wx * cz),
                         fz + (bx * ry - by * rx) + (wx * cy - wy * cx)])

    # ---- extras for tests, runners and the experiment ---------------------------------------

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def contacts(self) -> tuple[np.ndarray, bool]:
        """(feet touching the ground (4,), anything else touching the ground)."""
        d = self.data
        feet = np.zeros(4, bool)
        other = False
        n = d.ncon
        if n:
            is_ground = self._is_ground
            foot_leg = self._foot_leg
            for a, b in d.contact.geom[:n].tolist():      # a handful of contacts: a plain loop
                if is_ground[a]:
                    leg = foot_leg[b]
                elif is_ground[b]:
                    leg = foot_leg[a]
                else:
                    continue
                if leg >= 0:
                    feet[leg] = True
                else:
                    other = True
        return feet, other

    def base_in_contact(self) -> bool:
        """True when the frame itself (plate, battery, arms, motors) touches the ground."""
        d = self.data
        if not d.ncon:
            return False
        g = d.contact.geom[: d.ncon]
        ground = self._is_ground
        hit = (ground[g[:, 0]] & self._is_base[g[:, 1]]) | (ground[g[:, 1]] & self._is_base[g[:, 0]])
        return bool(np.any(hit))

    # ---- the scene's truth (tests, the sim's truth stream, the snapshot) ---------------------

    def object_poses_ned(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each object's centre (NED, m) and orientation (quaternion, its frame -> NED)."""
        q = self.data.qpos
        out = {}
        for o, a in zip(self.scene.objects, self._ix.object_qpos.tolist(), strict=True):
            out[o.name] = (flip_vec(q[a:a + 3]), flip_quat(q[a + 3:a + 7]))
        return out

    def gripper_contacts(self) -> list[set[str]]:
        """Per leg, the objects its fingers touch now (truth: what a gripper holds)."""
        d = self.data
        out: list[set[str]] = [set() for _ in self.robot.legs]
        names = [o.name for o in self.scene.objects]
        for a, b in d.contact.geom[: d.ncon].tolist():
            for f, o in ((a, b), (b, a)):
                leg, obj = self._finger_leg[f], self._object_of_geom[o]
                if leg >= 0 and obj >= 0:
                    out[leg].add(names[obj])
        return out

    def foot_forces_n(self) -> np.ndarray:
        """Normal force (N) on each foot from the ground and blocks (truth: weight carried)."""
        m, d = self.model, self.data
        out = np.zeros(len(self.robot.legs))
        f6 = np.zeros(6)
        for i in range(d.ncon):
            a, b = d.contact.geom[i]
            leg = self._foot_leg[b] if self._is_ground[a] else self._foot_leg[a] if self._is_ground[b] else -1
            if leg >= 0:
                mujoco.mj_contactForce(m, d, i, f6)
                out[leg] += abs(f6[0])
        return out

    def pose_ned(self) -> tuple[np.ndarray, np.ndarray]:
        """Body origin (NED, m) and quaternion FRD -> NED, without the contact scan."""
        return flip_vec(self.data.qpos[0:3]), flip_quat(self.data.qpos[3:7])

    def tilt_rad(self) -> float:
        """Angle between the body's down axis and the world's down axis."""
        q = self.data.qpos
        c = 1.0 - 2.0 * (q[4] * q[4] + q[5] * q[5])          # R[2, 2] of the base quaternion
        return math.acos(max(-1.0, min(1.0, c)))

    def foot_positions_body_frd(self) -> np.ndarray:
        """MuJoCo foot sites (4, 3) in the body frame (FRD), m."""
        d, ix = self.data, self._ix
        R = quat_to_mat(d.qpos[3:7])
        rel = (d.site_xpos[ix.foot_site] - d.qpos[0:3]) @ R
        return flip_vec(rel)

    def foot_positions_ned(self) -> np.ndarray:
        """MuJoCo foot sites (4, 3) in the world (NED), m."""
        return flip_vec(self.data.site_xpos[self._ix.foot_site])

    def set_joint_state(self, legs_rad: np.ndarray) -> None:
        """Put the servo joints exactly at legs_rad + zero offset (kinematics only; no stepping)."""
        legs, _ = self._check_goals(legs_rad, np.full(4, self.robot.gripper.open_rad))
        self.data.qpos[self._ix.servo_q] = legs + self._offset
        mujoco.mj_kinematics(self.model, self.data)
