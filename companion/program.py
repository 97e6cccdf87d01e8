"""The companion's program, assembled once for both clocks.

:class:`CompanionProgram` wires the parts that decide what the robot does: the body (gait
engine and 200 Hz leg loop over a :class:`companion.servo.interfaces.ServoBus`), the MAVLink
component 1/191 with its supervisor, rotor assist, the ground-pose estimator, line keeping and
the onboard calibration, all on one ``clock`` and all attached to one
:class:`companion.router.Router`. What it is given decides where it runs:

* real time (:class:`companion.app.CompanionApp`): the Dynamixel driver on a serial port or
  the emulator's pty, a router whose endpoints are sockets and serial ports, the monotonic
  clock, and two threads (the leg loop's and the router's);
* lockstep (:mod:`mav_sim_stub.lockstep`): an in-process servo bus on the MuJoCo joints, a
  router whose endpoints are in-process socket pairs to the FC stub, the mocap and the
  experiment's client, and the simulated clock; the runner calls :meth:`Body.tick` and
  :meth:`Router.run_once` itself.

Nothing here knows which. The program never opens or closes a port: its caller does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from companion.body import STARTUP_GUARD_FOOT_M, Body
from companion.component import CompanionComponent
from companion.ground_nav import GroundNav
from companion.line_keeping import LineKeeper
from companion.onboard_calibration import OnboardCalibration
from companion.rotor_assist import RotorAssistController
from companion.router import Router
from companion.servo.interfaces import ServoBus
from companion.supervisor import Supervisor, SupervisorConfig
from foundation.assist_params import AssistParams, load_assist
from foundation.estimator_params import EstimatorParams, load_estimator
from foundation.params import (
    Calibration,
    GaitParams,
    RobotParams,
    apply_calibration,
    load_calibration,
    load_gait,
    load_robot,
)

CALIBRATION_SAMPLE_S = 0.02     # CALIBRATE averages the holds at 50 Hz
LINE_KEEPING_MODES = ("cycles", "ticks", "trim")


@dataclass(frozen=True)
class CompanionParams:
    """Every params file the program runs on, loaded and checked.

    ``robot`` already has the calibration folded into its servo map (the driver reads and
    writes calibrated joint angles); ``calibration`` is that calibration (None: none).
    """

    robot: RobotParams
    gait: GaitParams
    assist: AssistParams
    estimator: EstimatorParams
    calibration: Calibration | None
    params_dir: Path

    @classmethod
    def load(cls, params_dir: Path, calibration_file: Path | None = None) -> CompanionParams:
        """The params folder's files; ``calibration_file`` (default ``calibration.toml`` in the
        folder, if there) holds the joint zero corrections.

        Raises:
            ParamsError: a missing, unreadable or invalid file, naming the file and key.
        """
        d = Path(params_dir)
        robot = load_robot(d / "robot.toml")
        cal_path = calibration_file if calibration_file is not None else d / "calibration.toml"
        calibration = load_calibration(cal_path, robot.leg_names) if cal_path.exists() else None
        if calibration is not None:
            robot = apply_calibration(robot, calibration)
        return cls(robot=robot, gait=load_gait(d / "gait.toml"), assist=load_assist(d / "assist.toml"),
                   estimator=load_estimator(d / "estimator.toml"), calibration=calibration, params_dir=d)


@dataclass(frozen=True)
class ProgramConfig:
    """What the program does, whichever clock it runs on (the CLI's options)."""

    servo_fault_ticks: int = 3           # ticks without feedback before a servo fault
    on_gcs_loss: str = "continue"
    feedback_every: int = 2              # read the legs' positions every N ticks (goals: every tick)
    split_reads: bool = True             # request positions at a tick's end, take them at the next start
    body_trim_hz: float = 50.0           # line keeping (LineKeeper) at this rate, 0 = off
    line_keeping: str = "cycles"         # "cycles", "ticks" (those + the body trim), "trim" (the trim alone)
    # SETUP_SIGNING for the GCS endpoint is taken only from these endpoints (the loopback-only
    # scripts endpoint by default: local processes are the trusted link)
    signing_setup_sources: frozenset[str] = frozenset({"scripts"})
    # research overrides of the line-keeping laws' gains, (name, value) pairs (LineKeeper)
    line_keeping_overrides: tuple[tuple[str, float], ...] = ()
    calibration_path: Path | None = None    # where CALIBRATE writes (default: params folder's calibration.toml)
    calibration_source: str = "robot"       # the written file's ``source``

    def check(self, control_rate_hz: float) -> None:
        """Raises ValueError for an option out of its range."""
        if self.line_keeping not in LINE_KEEPING_MODES:
            raise ValueError(f"line_keeping must be cycles, ticks or trim, got {self.line_keeping!r}")
        hz = self.body_trim_hz
        if not (isinstance(hz, (int, float)) and 0.0 <= hz <= control_rate_hz):
            raise ValueError(f"body_trim_hz {hz!r} must be in [0, {control_rate_hz:g}] (0 = off)")


class CompanionProgram:
    """The companion's parts, wired together (see the module doc).

    Args:
        params: the loaded params.
        config: the program's options.
        bus: the servo bus, open (the program never closes it).
        router: the router, its endpoints added ("fc" first); timers are registered on it.
        clock: monotonic seconds for every part (wall clock, or the simulation's).

    After construction the body has read where the legs are and planned the return to stance
    if they were elsewhere (:attr:`startup_note`); nothing moves until the body is ticked.

    Raises:
        ValueError: a config option out of range. ServoFault: the bus cannot be read.
        GaitReachError: the measured pose is unsolvable.
    """

    def __init__(self, params: CompanionParams, config: ProgramConfig, bus: ServoBus, router: Router, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 log_path: Path | None = None):
        gait = params.gait
        config.check(gait.common.control_rate_hz)
        self.params, self.config, self.router, self.clock = params, config, router, clock
        assist = params.assist
        self.body = body = Body(params.robot, gait, bus, log_path=log_path,
                                fault_after_ticks=config.servo_fault_ticks, feedback_every=config.feedback_every,
                                split_reads=config.split_reads, clock=clock, sleep=sleep,
                                min_assist_fraction=assist.straight_canter_min_weight_fraction)
        self.startup_note = body.startup()
        self.component = comp = CompanionComponent(Supervisor(SupervisorConfig(
            on_gcs_loss=config.on_gcs_loss, max_rotor_assist=assist.max_weight_fraction,
            default_rotor_assist=assist.default_weight_fraction,
            straight_canter_min_assist=assist.straight_canter_min_weight_fraction,
            straight_canter_when_assisted=assist.straight_canter_when_assisted)), clock=clock)
        comp.signing_setup_sources = config.signing_setup_sources
        body.attach(comp)
        comp.attach(router)
        robot = params.robot
        body.assist = RotorAssistController(
            assist, mass_kg=robot.body.mass_kg, rotor_count=robot.rotors.count,
            max_thrust_n=robot.rotors.max_thrust_n, send=comp.send_message, mav=comp.mav,
            telemetry=lambda: comp.fc.telemetry, fc_sysid=comp.fc.fc_sysid, fc_compid=comp.fc.fc_compid,
            clock=clock)
        comp.fc_listeners.append(body.assist.on_fc_message)
        router.call_every(1.0 / assist.stream_rate_hz, body.assist.tick)
        # the ground-pose estimator: legs + FC attitude + mocap/vision in, ExternalNav to the FC
        self.nav = nav = GroundNav(params.estimator, body.engine.kin, comp.send_message, comp.mav,
                                   fc_sysid=comp.fc.fc_sysid, fc_compid=comp.fc.fc_compid, clock=clock)
        comp.fc_listeners.append(nav.on_fc_message)
        comp.pose_listeners.append(nav.on_external_pose)
        comp.telemetry_sources.append(nav.named_values)
        body.joint_listeners.append(nav.on_joints)
        router.call_every(1.0 / params.estimator.forward.rate_hz, nav.tick)
        self.keeper: LineKeeper | None = None
        if config.body_trim_hz > 0:
            self.keeper = LineKeeper(nav, body.engine, body.request_trim,
                                     correct=body.request_correction if config.line_keeping != "trim" else None,
                                     trim=config.line_keeping != "cycles",
                                     line_source=lambda: body.walk_line,
                                     overrides=dict(config.line_keeping_overrides))
            router.call_every(1.0 / config.body_trim_hz, self.keeper.tick)
        # CALIBRATE: the hip-yaw routine on four feet with the estimator's pose, then the fit
        self.calibrator = OnboardCalibration(body, nav, comp, router.call_soon, params_dir=params.params_dir,
                                             applied=params.calibration, leg_names=robot.leg_names,
                                             path=config.calibration_path, source=config.calibration_source,
                                             clock=clock)
        body.calibrator = self.calibrator
        comp.calibration_pose_check = nav.external_pose_problem
        comp.ground_pose = nav.ground_pose
        router.call_every(CALIBRATION_SAMPLE_S, self.calibrator.sample)
        if not body.engine.is_standing and body.startup_offset_m > STARTUP_GUARD_FOOT_M:
            comp.startup_return()                # restarted mid-motion: the supervisor must know
