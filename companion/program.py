"""The companion's program, assembled once for both clocks.

:class:`CompanionProgram` wires the parts that decide what the robot does: the body (gait
engine and 200 Hz leg loop over a :class:`companion.servo.interfaces.ServoBus`), the MAVLink
component 1/191 with its supervisor, rotor assist, the ground-pose estimator, line keeping and
the onboard calibration, all on one ``clock`` and all attached to one
:class:`companion.router.Router`. What it is given decides where it runs:

* real time (:class:`companion.app.CompanionApp`): the leg loop in a process of its own (the
  body, the gait engine, the Dynamixel driver on a serial port or the emulator's pty:
  :class:`companion.leg_loop.legs.ProcessLegs`), a router whose endpoints are sockets and serial
  ports, the monotonic clock, the router in its thread;
* lockstep (:mod:`mav_sim_stub.lockstep`): the leg loop in process
  (:class:`companion.leg_loop.legs.InProcessLegs`) on an in-process servo bus on the MuJoCo
  joints, a router whose endpoints are in-process socket pairs to the FC stub, the mocap and
  the experiment's client, and the simulated clock; the runner ticks the legs and runs the
  router itself.

Either way the supervisor side talks to the legs only through the leg loop's messages
(:mod:`companion.leg_loop`): the program's ``body`` is a :class:`companion.leg_loop.proxy.BodyProxy`.

Nothing here knows which. The program never opens or closes a port: its caller does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from companion.component import CompanionComponent
from companion.ground_nav import GroundNav
from companion.leg_loop.legs import QUIET_US, SWITCH_US, BodySpec
from companion.line_keeping import LineKeeper
from companion.onboard_calibration import OnboardCalibration
from companion.rotor_assist import RotorAssistController
from companion.router import Router
from companion.supervisor import Supervisor, SupervisorConfig
from foundation.assist_params import AssistParams, load_assist
from foundation.estimator_params import EstimatorParams, load_estimator
from foundation.grasp_params import GraspParams, LandingParams, load_grasp, load_landing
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
LEG_LOOP_WATCH_S = 0.05         # heartbeat to the leg loop and the assist's state, 20 Hz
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
    grasp: GraspParams | None = None        # None: the bundled grasp.toml (CompanionParams.load reads the folder's)
    landing: LandingParams | None = None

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
                   estimator=load_estimator(d / "estimator.toml"), calibration=calibration, params_dir=d,
                   grasp=load_grasp(d / "grasp.toml"), landing=load_landing(d / "landing.toml"))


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

    def body_spec(self, params: CompanionParams, log_path: Path | None = None, spin_us: float = 500.0,
                  quiet_us: float = QUIET_US, switch_us: float = SWITCH_US) -> BodySpec:
        """What the leg loop needs to build the body with these options."""
        return BodySpec(robot=params.robot, gait=params.gait, fault_after_ticks=self.servo_fault_ticks,
                        feedback_every=self.feedback_every, split_reads=self.split_reads,
                        min_assist_fraction=params.assist.straight_canter_min_weight_fraction,
                        spin_us=spin_us, quiet_us=quiet_us, switch_us=switch_us, log_path=log_path, grasp=params.grasp, landing=params.landing)

    def check(self, control_rate_hz: float) -> None:
        """Raises ValueError for an option out of its range."""
        if self.line_keeping not in LINE_KEEPING_MODES:
            raise ValueError(f"line_keeping must be cycles, ticks or trim, got {self.line_keeping!r}")
        hz = self.body_trim_hz
        if not (isinstance(hz, (int, float)) and 0.0 <= hz <= control_rate_hz):
            raise ValueError(f"body_trim_hz {hz!r} must be in [0, {control_rate_hz:g}] (0 = off)")


def payload_limits(params: CompanionParams) -> dict:
    """The supervisor's carry limits: grasp.toml's, and the robot's mass and full thrust."""
    g = params.grasp if params.grasp is not None else load_grasp()
    r = params.robot
    return {"max_payload_kg": g.max_payload_kg, "max_hover_throttle": g.max_hover_throttle,
            "robot_mass_kg": r.body.mass_kg, "full_thrust_n": r.rotors.count * r.rotors.max_thrust_n}


class CompanionProgram:
    """The companion's parts, wired together (see the module doc).

    Args:
        params: the loaded params.
        config: the program's options.
        legs: where the leg loop runs (:class:`companion.leg_loop.legs.ProcessLegs` or
            :class:`~companion.leg_loop.legs.InProcessLegs`), not started yet: the program
            starts it (the bus opened, the legs read, the return to stance planned if they were
            elsewhere: :attr:`startup_note`).
        router: the router, its endpoints added ("fc" first); timers are registered on it.
        clock: monotonic seconds for every part (wall clock, or the simulation's).
        background: runs long work off the router's thread (the calibration's fit; default: a
            thread; the lockstep runner runs it at once, so the run stays deterministic).

    Raises:
        ValueError: a config option out of range. ServoFault: the bus cannot be opened or read.
        GaitReachError: the measured pose is unsolvable. RealTimeError: a priority refused.
    """

    def __init__(self, params: CompanionParams, config: ProgramConfig, legs, router: Router, *,
                 clock: Callable[[], float] = time.monotonic,
                 background: Callable[[Callable[[], None]], None] | None = None):
        gait = params.gait
        config.check(gait.common.control_rate_hz)
        self.params, self.config, self.router, self.clock = params, config, router, clock
        assist = params.assist
        self.legs = legs
        self.body = body = legs.start()
        self.startup_note = body.startup_note
        self.component = comp = CompanionComponent(Supervisor(SupervisorConfig(
            on_gcs_loss=config.on_gcs_loss, max_rotor_assist=assist.max_weight_fraction,
            default_rotor_assist=assist.default_weight_fraction,
            straight_canter_min_assist=assist.straight_canter_min_weight_fraction,
            straight_canter_when_assisted=assist.straight_canter_when_assisted,
            **payload_limits(params))), clock=clock)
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
                                             clock=clock, background=background)
        body.calibrator = self.calibrator
        comp.calibration_pose_check = nav.external_pose_problem
        comp.ground_pose = nav.ground_pose
        router.call_every(CALIBRATION_SAMPLE_S, self.calibrator.sample)
        # the leg loop's heartbeat, the assist's state for the gait's hand-over, its watchdog
        router.call_every(LEG_LOOP_WATCH_S, body.watch)
        if body.started.holding:
            # restarted mid-motion: the legs hold the measured pose until the supervisor sends
            # them to stance (queued before the router's first message; a leg loop started
            # again later reports it through the proxy)
            comp.startup_return()
