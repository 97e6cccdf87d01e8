"""The lockstep runner: the companion's own program on the simulated clock, against the world.

:class:`LockstepSim` builds the companion's program (:class:`companion.program.CompanionProgram`,
the very object the robot runs) and supplies only what a runner must: a clock (the MuJoCo
world's time), a servo bus (:class:`mav_sim_stub.lockstep.servo_bus.InProcessServoBus`) and
MAVLink links (:mod:`mav_sim_stub.lockstep.pipes`): the FC link to the FC stub
(:class:`mav_sim_stub.fc.firmware.FlightController` flying the same world), the ground-station
endpoint on which a mocap stand-in sends ATT_POS_MOCAP, and the scripts endpoint on which the
experiment's client (:class:`mav_sim_stub.lockstep.client.LockstepClient`) sends its commands.
Every message crosses as bytes through the companion's router, as on the robot.

One control period (:meth:`step`, 1 / control rate, the paper's 5 ms):

1. the body ticks (servo feedback in, the gait engine, goals out; the next read requested);
2. the router runs once (every message that arrived, every timer due: the component's
   telemetry and watchdogs, the estimator's forward, line keeping, rotor assist, calibration);
3. the client reads what came back and sends its heartbeat when due;
4. the world advances by FC periods: physics steps, then one FC step and its MAVLink traffic,
   then the mocap sample when due (sent now, or after ``MocapConfig.delay_s``).

Rates are declared (:mod:`foundation.rates`) and checked to divide. No wall clock is read: a run
is a function of its inputs and seeds, bit for bit on one machine. A run ends early when the
robot falls (:class:`mav_sim_stub.physics.lockstep.FallCriteria`), the physics diverges or the
program raises; :meth:`run_until` reports which, never silently.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.program import CompanionParams, CompanionProgram, ProgramConfig
from companion.router import Router
from foundation.errors import MorphoGearError
from foundation.params import RobotParams
from foundation.rates import ratio
from mav_sim_stub.fc.firmware import FlightController
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.physics.lockstep import FallCriteria
from mav_sim_stub.physics.mocap import MocapPose, MocapSource, vehicle_pose_fn
from mav_sim_stub.physics.world import SimulationDiverged, VehicleInputError

from .client import CLIENT_COMPID, CLIENT_SYSID, LockstepClient
from .pipes import FcPipe, MavPeer, PipeLink, socket_pair
from .servo_bus import InProcessServoBus

MOCAP_SYSID = 245            # a ground computer (as the real-time sim's --mocap)
MOCAP_COMPID = 197           # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY


class RunEnded(MorphoGearError):
    """The run cannot go on: ``status`` is ``fell``, ``diverged`` or ``error``, ``reason`` says why."""

    def __init__(self, status: str, reason: str):
        self.status, self.reason = status, reason
        super().__init__(f"{status}: {reason}")


@dataclass(frozen=True)
class MocapConfig:
    """The motion-capture stand-in: the body's truth pose with noise, recorded at ``rate_hz`` for
    the metrics and, with ``to_companion``, sent at ``send_rate_hz`` (default: every sample) to
    its ground-station endpoint as ATT_POS_MOCAP, ``delay_s`` after it was taken (a mocap
    system's and a network's latency)."""

    rate_hz: float = 100.0
    position_sigma_m: float = 0.0003
    to_companion: bool = True
    send_rate_hz: float | None = None
    delay_s: float = 0.0
    seed: int = 0
    # (start, end) s of simulated time in which nothing reaches the companion (a mocap dropout:
    # the markers out of view, a network outage); the metrics' recording goes on
    dropouts_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 0.5):
            raise ValueError(f"mocap delay must be in [0, 0.5] s, got {self.delay_s!r}")
        ratio(self.rate_hz, self.send_rate_hz or self.rate_hz, "mocap", "mocap to the companion")

    @property
    def send_every(self) -> int:
        return ratio(self.rate_hz, self.send_rate_hz or self.rate_hz, "mocap", "mocap to the companion")


class LockstepSim:
    """The companion's program, the FC stub and the world on one simulated clock (module doc).

    Args:
        params: the companion's params (its calibration folded in).
        config: the program's options (line keeping etc.).
        vehicle: the MuJoCo world, standing where the run starts.
        world_robot: the params the simulated servos were set up with (the nominal map).
        fc_params: the FC stub's parameters.
        mocap: the mocap stand-in (None: none).
        fall: when the robot counts as fallen.

    Raises:
        ValueError: rates that do not divide. ServoFault, GaitReachError: the program's start-up.
    """

    def __init__(self, params: CompanionParams, config: ProgramConfig, vehicle, *, world_robot: RobotParams,
                 fc_params: FcParams, mocap: MocapConfig | None = MocapConfig(),
                 fall: FallCriteria | None = None):
        self.vehicle = vehicle
        rates = vehicle.rates
        control_hz = params.gait.common.control_rate_hz
        self.fc = FlightController(vehicle, fc_params, robot=world_robot)
        self._fc_per_control = ratio(self.fc.loop_hz, control_hz, "FC loop", "control")
        self._physics_per_fc = ratio(rates.physics_hz, self.fc.loop_hz, "physics", "FC loop")
        self.fc_dt_s = 1.0 / self.fc.loop_hz
        self.control_dt_s = 1.0 / control_hz
        clock = self.clock = lambda: self.vehicle.time_s
        self.router = Router(clock=clock)
        self._socks = []
        a, b = self._pair()
        self.router.add_endpoint("fc", PipeLink("fc", a))
        self.fc_pipe = FcPipe(self.fc, b)
        a, b = self._pair()
        self.router.add_endpoint("scripts", PipeLink("scripts", a))
        self.client = LockstepClient(MavPeer(b, CLIENT_SYSID, CLIENT_COMPID, "scripts"), self)
        a, b = self._pair()
        self.router.add_endpoint("gcs", PipeLink("gcs", a))
        self._gcs = MavPeer(b, MOCAP_SYSID, MOCAP_COMPID, "gcs")
        self.mocap = mocap
        self.mocap_samples: list[MocapPose] = []
        self._mocap_source = None
        self._mocap_every = 0
        self._mocap_queue: collections.deque = collections.deque()
        if mocap is not None:
            self._mocap_every = ratio(self.fc.loop_hz, mocap.rate_hz, "FC loop", "mocap")
            self._mocap_send_every = mocap.send_every
            self._mocap_source = MocapSource(vehicle_pose_fn(vehicle), rate_hz=mocap.rate_hz,
                                             position_sigma_m=mocap.position_sigma_m, seed=mocap.seed)
        self.bus = InProcessServoBus(params.robot, world_robot, vehicle, clock)
        self.program = CompanionProgram(params, config, self.bus, self.router, clock=clock,
                                        sleep=self._no_sleep)
        self.fall = fall or FallCriteria()
        self._start_height_m = -float(vehicle.pose_ned()[0][2])
        self.max_tilt_rad = 0.0
        self.fc_hooks: list[Callable] = []         # (fc, dt_s) after every FC step (energy meters)
        self.observers: list[Callable] = []        # (sim) after every control period (recorders)
        self.ticks = 0
        self._fc_steps = 0
        self.ended: RunEnded | None = None

    def _pair(self):
        a, b = socket_pair()
        self._socks += [a, b]
        return a, b

    @staticmethod
    def _no_sleep(_s: float) -> None:
        raise RuntimeError("the lockstep runner ticks the body itself; its real-time loop must not run")

    @property
    def time_s(self) -> float:
        return self.vehicle.time_s

    # ---- one control period --------------------------------------------------------------------

    def step(self) -> None:
        """One control period (see the module doc).

        Raises:
            RunEnded: the robot fell, the physics diverged, or the world refused the program's
                goals (a bug on either side; the reason says which).
        """
        if self.ended is not None:
            raise self.ended
        try:
            self._step()
        except RunEnded as exc:
            self.ended = exc
            raise
        except SimulationDiverged as exc:
            self.ended = RunEnded("diverged", exc.reason)
            raise self.ended from exc
        except VehicleInputError as exc:
            self.ended = RunEnded("error", f"the world refused the goals at t = {self.time_s:.3f} s: {exc}")
            raise self.ended from exc

    def _step(self) -> None:
        self.program.body.tick()
        self.router.run_once(0.0)
        self.client.tick(self.time_s)
        v, fc = self.vehicle, self.fc
        for _ in range(self._fc_per_control):
            v.step(self.fc_dt_s)
            fc.step(self.fc_dt_s)
            self.fc_pipe.pump()
            self._fc_steps += 1
            for hook in self.fc_hooks:
                hook(fc, self.fc_dt_s)
            if self._mocap_every and self._fc_steps % self._mocap_every == 0:
                self._mocap()
            if self._mocap_queue and self._mocap_queue[0][0] <= v.time_s + 1e-9:
                self._send_mocap()
        self.ticks += 1
        self._check_fall()
        for obs in self.observers:
            obs(self)

    def _mocap(self) -> None:
        p = self._mocap_source.sample()
        self.mocap_samples.append(p)
        if self.mocap.to_companion and (len(self.mocap_samples) - 1) % self._mocap_send_every == 0 \
                and not any(a <= p.time_s < b for a, b in self.mocap.dropouts_s):
            self._mocap_queue.append((p.time_s + self.mocap.delay_s, p))

    def _send_mocap(self) -> None:
        mav = self._gcs.mav
        frames = bytearray()
        while self._mocap_queue and self._mocap_queue[0][0] <= self.vehicle.time_s + 1e-9:
            _, p = self._mocap_queue.popleft()
            q, pos = p.quaternion_wxyz, p.position_ned_m
            msg = mav.att_pos_mocap_encode(int(p.time_s * 1e6), [float(q[0]), float(q[1]), float(q[2]), float(q[3])],
                                           float(pos[0]), float(pos[1]), float(pos[2]))
            frames += msg.pack(mav)
        self._gcs.send_bytes(bytes(frames))

    def _check_fall(self) -> None:
        v, f = self.vehicle, self.fall
        tilt = v.tilt_rad()
        self.max_tilt_rad = max(self.max_tilt_rad, tilt)
        if tilt > f.max_tilt_rad:
            raise RunEnded("fell", f"body tilted {math.degrees(tilt):.1f} deg (limit "
                                   f"{math.degrees(f.max_tilt_rad):.0f}) at t = {v.time_s:.2f} s")
        if self.ticks % 2:
            return          # height and frame contact at half the control rate (a fall takes longer)
        h = -float(v.pose_ned()[0][2])
        if h < f.min_height_fraction * self._start_height_m:
            raise RunEnded("fell", f"body down to {h * 100:.1f} cm (started at {self._start_height_m * 100:.1f} cm) "
                                   f"at t = {v.time_s:.2f} s")
        if f.frame_contact and v.base_in_contact():
            raise RunEnded("fell", f"the frame touched the ground at t = {v.time_s:.2f} s")

    # ---- running -------------------------------------------------------------------------------

    def run_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Step until ``done()`` (checked before each period) or ``timeout_s`` of simulated time
        has passed; True if it was done. Raises RunEnded (see :meth:`step`)."""
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"timeout must be finite and >= 0, got {timeout_s!r}")
        n = int(math.ceil(timeout_s / self.control_dt_s - 1e-9))
        for _ in range(n):
            if done():
                return True
            self.step()
        return done()

    def run_for(self, seconds: float) -> None:
        """Step for ``seconds`` of simulated time."""
        self.run_until(lambda: False, seconds)

    def close(self) -> None:
        self.router.stop()
        for s in self._socks:
            s.close()
        self._socks = []

    def __enter__(self) -> LockstepSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- what the metrics read -----------------------------------------------------------------

    def mocap_track(self, t0_s: float = -math.inf, t1_s: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
        """(times (N,), NED positions (N, 3)) of the mocap samples in [t0, t1]."""
        s = [p for p in self.mocap_samples if t0_s - 1e-9 <= p.time_s <= t1_s + 1e-9]
        if not s:
            return np.zeros(0), np.zeros((0, 3))
        return np.array([p.time_s for p in s]), np.array([p.position_ned_m for p in s])
