"""The companion process: FC link + router + component 1/191 + body (gait engine on the servos).

The addresses decide the transports (``tcp:127.0.0.1:5760`` or ``serial:/dev/ttyAMA0:921600``
for the FC; a pty path or ``/dev/ttyUSB0`` for the servos); nothing here knows whether the
vehicle is simulated. :class:`CompanionApp` opens everything in order and closes it in reverse
(a context manager): the servo bus first (ping, model check, limits, torque), the body's
start-up from the measured pose, the router with its endpoints, then the loops.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from companion.body import STARTUP_GUARD_FOOT_M, Body
from companion.component import CompanionComponent
from companion.ground_nav import GroundNav, LineKeeper
from companion.onboard_calibration import OnboardCalibration
from companion.rotor_assist import RotorAssistController
from companion.router import Router
from companion.servo.driver import DynamixelBus
from companion.signing import EndpointSigning, load_key
from companion.supervisor import Supervisor, SupervisorConfig
from companion.tlog import TlogWriter
from foundation.assist_params import load_assist
from foundation.estimator_params import load_estimator
from foundation.params import (
    apply_calibration,
    default_params_dir,
    load_calibration,
    load_gait,
    load_robot,
)

log = logging.getLogger(__name__)

CALIBRATION_SAMPLE_S = 0.02     # CALIBRATE averages the holds at 50 Hz


@dataclass(frozen=True)
class CompanionConfig:
    """Where the companion connects and what it logs."""

    fc: str = "tcp:127.0.0.1:5760"
    servos: str = "/dev/ttyUSB0"
    scripts: str | None = "udpout:127.0.0.1:14540"
    gcs: str | None = "udpout:127.0.0.1:14550"
    params_dir: Path | None = None
    log_dir: Path | None = None
    servo_latency_ms: float = 16.0       # USB adapter latency timer; 1 on a pty or tuned FTDI
    servo_fault_ticks: int = 3           # ticks without feedback before a servo fault
    on_gcs_loss: str = "continue"
    torque_on_exit: str = "hold"
    gcs_signing_key: Path | None = None  # key file (mode 0600): GCS endpoint requires signing
    fc_signing_key: Path | None = None   # key file: FC link signed both ways (ArduPilot SETUP_SIGNING)
    scripts_allow_remote: bool = False   # scripts endpoint: accept UDP peers outside 127.0.0.0/8
    rt_priority: int | None = None       # SCHED_FIFO priority of the 200 Hz loop thread, or None
    feedback_every: int = 2              # read the legs' positions every N ticks (goals: every tick)
    split_reads: bool = True             # request positions at a tick's end, take them at the next start
    spin_us: float = 500.0               # the loop wakes this early and spins to each deadline (0: sleep only)
    body_trim_hz: float = 50.0           # line keeping (LineKeeper) at this rate, 0 = off
    line_keeping: str = "cycles"         # with body_trim_hz: "cycles" (per-cycle corrections),
    #                                      "ticks" (those + the body trim), "trim" (the trim alone)


class CompanionApp:
    """Everything the companion runs, opened and closed in order.

    Raises: ParamsError, SigningError (bad key file), ValueError (body_trim_hz) before anything is
    opened; on enter:
    ServoFault (missing servo, model mismatch, port), LinkError.
    """

    def __init__(self, config: CompanionConfig):
        if not 0.0 <= config.spin_us <= 2000.0:
            raise ValueError(f"spin_us must be in 0..2000 (of a 5000 us tick), got {config.spin_us!r}")
        self.config = config
        d = config.params_dir or default_params_dir()
        self.params_dir = d
        self.robot = load_robot(d / "robot.toml")
        # the joint zero corrections of morphogear calibrate, folded into the servo map (the
        # driver then reads and writes calibrated joint angles); no file: no corrections
        self.calibration = (load_calibration(d / "calibration.toml", self.robot.leg_names)
                            if (d / "calibration.toml").exists() else None)
        if self.calibration is not None:
            self.robot = apply_calibration(self.robot, self.calibration)
        self.gait = load_gait(d / "gait.toml")
        self.assist = load_assist(d / "assist.toml")
        self.estimator_params = load_estimator(d / "estimator.toml")
        if config.line_keeping not in ("cycles", "ticks", "trim"):
            raise ValueError(f"line_keeping must be cycles, ticks or trim, got {config.line_keeping!r}")
        hz = config.body_trim_hz
        if not (isinstance(hz, (int, float)) and 0.0 <= hz <= self.gait.common.control_rate_hz):
            raise ValueError(f"body_trim_hz {hz!r} must be in [0, {self.gait.common.control_rate_hz:g}] (0 = off)")
        # key files are checked here, like the params: a bad one stops before anything opens
        self.gcs_key = load_key(config.gcs_signing_key) if config.gcs_signing_key else None
        self.fc_key = load_key(config.fc_signing_key) if config.fc_signing_key else None
        self.bus: DynamixelBus | None = None
        self.body: Body | None = None
        self.router: Router | None = None
        self.component: CompanionComponent | None = None
        self.nav: GroundNav | None = None
        self.keeper: LineKeeper | None = None
        self.calibrator: OnboardCalibration | None = None
        self.tlog: TlogWriter | None = None
        self.startup_note = ""

    def __enter__(self) -> CompanionApp:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        c = self.config
        # the 200 Hz loop shares the interpreter with the router thread: with CPython's default
        # 5 ms GIL switch interval a servo reply could wait a whole tick for the GIL
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        stamp = time.strftime("%Y%m%d-%H%M%S")
        if c.log_dir is not None:
            Path(c.log_dir).mkdir(parents=True, exist_ok=True)
        self.bus = DynamixelBus(self.robot, c.servos, latency_timer_ms=c.servo_latency_ms,
                                torque_on_close=c.torque_on_exit, torque_on_error=c.torque_on_exit)
        self.bus.open()
        csv_path = Path(c.log_dir) / f"joints-{stamp}.csv" if c.log_dir is not None else None
        self.body = Body(self.robot, self.gait, self.bus, log_path=csv_path,
                         fault_after_ticks=c.servo_fault_ticks, feedback_every=c.feedback_every,
                         split_reads=c.split_reads,
                         min_assist_fraction=self.assist.straight_canter_min_weight_fraction)
        self.body.spin_s = c.spin_us * 1e-6
        self.startup_note = self.body.startup()
        self.router = Router()
        self.router.add_endpoint("fc", c.fc, signing=EndpointSigning(self.fc_key, link_id=1)
                                 if self.fc_key else None)
        if c.scripts:
            self.router.add_endpoint("scripts", c.scripts, loopback_only=not c.scripts_allow_remote)
        if c.gcs:
            self.router.add_endpoint("gcs", c.gcs, signing=EndpointSigning(self.gcs_key, link_id=2)
                                     if self.gcs_key else None)
        if c.log_dir is not None:
            self.tlog = TlogWriter(Path(c.log_dir) / f"session-{stamp}.tlog")
            self.router.frame_hooks.append(self.tlog.write)
        assist = self.assist        # loaded (and checked) in __init__, before anything opens
        self.component = CompanionComponent(Supervisor(SupervisorConfig(
            on_gcs_loss=c.on_gcs_loss, max_rotor_assist=assist.max_weight_fraction,
            default_rotor_assist=assist.default_weight_fraction,
            straight_canter_min_assist=assist.straight_canter_min_weight_fraction,
            straight_canter_when_assisted=assist.straight_canter_when_assisted)))
        # SETUP_SIGNING for the GCS endpoint is taken from the scripts endpoint only while it
        # accepts loopback peers only (local processes are the trusted link)
        self.component.signing_setup_sources = frozenset() if c.scripts_allow_remote else frozenset({"scripts"})
        self.body.attach(self.component)
        self.component.attach(self.router)
        comp = self.component
        self.body.assist = RotorAssistController(
            assist, mass_kg=self.robot.body.mass_kg, rotor_count=self.robot.rotors.count,
            max_thrust_n=self.robot.rotors.max_thrust_n, send=comp.send_message, mav=comp.mav,
            telemetry=lambda: comp.fc.telemetry, fc_sysid=comp.fc.fc_sysid, fc_compid=comp.fc.fc_compid)
        comp.fc_listeners.append(self.body.assist.on_fc_message)
        self.router.call_every(1.0 / assist.stream_rate_hz, self.body.assist.tick)
        # the ground-pose estimator: legs + FC attitude + mocap/vision in, ExternalNav to the FC
        self.nav = nav = GroundNav(self.estimator_params, self.body.engine.kin, comp.send_message, comp.mav,
                                   fc_sysid=comp.fc.fc_sysid, fc_compid=comp.fc.fc_compid)
        comp.fc_listeners.append(nav.on_fc_message)
        comp.pose_listeners.append(nav.on_external_pose)
        comp.telemetry_sources.append(nav.named_values)
        self.body.joint_listeners.append(nav.on_joints)
        self.router.call_every(1.0 / self.estimator_params.forward.rate_hz, nav.tick)
        if c.body_trim_hz > 0:
            self.keeper = LineKeeper(nav, self.body.engine, self.body.request_trim,
                                     correct=self.body.request_correction if c.line_keeping != "trim" else None,
                                     trim=c.line_keeping != "cycles",
                                     line_source=lambda: self.body.walk_line)
            self.router.call_every(1.0 / c.body_trim_hz, self.keeper.tick)
        # CALIBRATE: the hip-yaw routine on four feet with the estimator's pose, then the fit
        self.calibrator = OnboardCalibration(self.body, nav, comp, self.router.call_soon, params_dir=self.params_dir,
                                             applied=self.calibration, leg_names=self.robot.leg_names)
        self.body.calibrator = self.calibrator
        comp.calibration_pose_check = nav.external_pose_problem
        comp.ground_pose = nav.ground_pose
        self.router.call_every(CALIBRATION_SAMPLE_S, self.calibrator.sample)
        if not self.body.engine.is_standing and self.body.startup_offset_m > STARTUP_GUARD_FOOT_M:
            comp.startup_return()                # restarted mid-motion: the supervisor must know
        self.body.start(rt_priority=c.rt_priority)
        self.router.start()

    def close(self) -> None:
        if self.router is not None:
            self.router.stop()
            self.router = None
        if self.body is not None:
            self.body.close()
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None
