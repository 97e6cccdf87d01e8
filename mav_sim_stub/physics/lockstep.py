"""The lockstep runner: controller ticks and physics advance together in one process.

No wall clock is involved: each control period (1 / CONTROL_HZ) the controller is ticked once,
its goals go to the servos, the world advances a whole number of physics steps in one call to
MuJoCo, and the mocap is sampled at its own rate. A run is deterministic for a seed and runs as
fast as the machine allows (``bench/sim_rtf.py`` measures how fast).

A run ends with a clear reason, never with silently wrong numbers: ``completed`` (the controller
said it was done), ``fell`` (tilt beyond the limit, the frame touched the ground, or the body
sank below a fraction of its start height), ``diverged`` (NaN or blown-up physics), ``refused``
(the controller raised a typed error) or ``timeout``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from foundation.rates import Rates, ratio

from .mocap import MocapSource, vehicle_pose_fn
from .world import MujocoVehicle, SimulationDiverged, VehicleInputError

_FLIP = np.array([1.0, -1.0, -1.0])     # NWU <-> NED (see frames)


@dataclass(frozen=True)
class ControlOutput:
    """One tick's goals (rad) and whether the controller has finished its job."""

    legs_rad: np.ndarray
    grippers_rad: np.ndarray
    done: bool = False


class Controller(Protocol):
    def tick(self, time_s: float) -> ControlOutput:
        """Goals for the next control period. May raise a typed error (ends the run as refused)."""


@dataclass(frozen=True)
class FallCriteria:
    """When a walking robot counts as fallen."""

    max_tilt_rad: float = math.radians(35.0)
    min_height_fraction: float = 0.5       # of the body height at the start
    frame_contact: bool = True             # plate/battery/arms/motors touching the ground


@dataclass(frozen=True)
class RunLog:
    """What a run recorded. Arrays are at the mocap rate."""

    status: str                 # completed | fell | diverged | refused | timeout
    reason: str
    sim_time_s: float
    wall_time_s: float
    mocap_time_s: np.ndarray    # (N,)
    mocap_ned_m: np.ndarray     # (N, 3)
    mocap_yaw_rad: np.ndarray   # (N,)
    truth_ned_m: np.ndarray     # (N, 3)
    max_tilt_rad: float
    control_ticks: int

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


class LockstepRunner:
    """Steps a controller and a :class:`MujocoVehicle` together."""

    def __init__(self, vehicle: MujocoVehicle, *, rates: Rates | None = None,
                 mocap: MocapSource | None = None, fall: FallCriteria | None = None,
                 mocap_seed: int = 0, fc=None, fc_hooks: list[Callable] | None = None):
        """
        Args:
            fc: optional flight controller (``mav_sim_stub.fc.firmware.FlightController``) on the
                same vehicle: each control period then advances as the FC's own loops, physics
                steps then one FC step (as ``SimLoop`` does), so the FC's attitude controller
                acts between gait ticks (rotor-assisted walking).
            fc_hooks: callables ``(fc, dt_s)`` run after every FC step (energy meters).

        Raises:
            ValueError: control or mocap rate does not divide the physics rate, mocap is
                faster than control, or the FC loop rate is not a whole multiple of the control
                rate and a divisor of the physics rate.
        """
        self.vehicle = vehicle
        self.fc = fc
        self.fc_hooks = list(fc_hooks or [])
        self._fc_every = 0
        self.rates = rates or vehicle.rates
        if self.rates.physics_hz != vehicle.rates.physics_hz:
            raise ValueError("runner and vehicle disagree on the physics rate")
        self.mocap = mocap or MocapSource(vehicle_pose_fn(vehicle), rate_hz=self.rates.mocap_hz,
                                          seed=mocap_seed)
        ratio(self.rates.physics_hz, self.rates.control_hz, "physics", "control")
        self._mocap_every = ratio(self.rates.control_hz, self.mocap.rate_hz, "control", "mocap")
        self.fall = fall or FallCriteria()
        self.last_mocap = None          # the latest mocap sample (closed-loop controllers read it)
        if fc is not None:
            ratio(self.rates.physics_hz, fc.loop_hz, "physics", "FC loop")
            self._fc_every = ratio(fc.loop_hz, self.rates.control_hz, "FC loop", "control")

    def _advance(self, dt_s: float) -> None:
        """One control period of physics (and FC steps, if an FC rides along)."""
        v = self.vehicle
        if self.fc is None:
            v.step(dt_s)
            return
        fc_dt = 1.0 / self.fc.loop_hz
        for _ in range(self._fc_every):
            v.step(fc_dt)
            self.fc.step(fc_dt)
            for h in self.fc_hooks:
                h(self.fc, fc_dt)

    def run(self, controller: Controller, max_time_s: float,
            on_tick: Callable[[int, MujocoVehicle], None] | None = None) -> RunLog:
        """Run until the controller is done, the robot falls, physics fails or time runs out.

        Args:
            controller: ticked once per control period.
            max_time_s: simulated-time budget (s), > 0.
            on_tick: optional callback after each control tick (video frames, progress).

        Raises:
            ValueError: non-positive max_time_s.
        """
        if not (math.isfinite(max_time_s) and max_time_s > 0):
            raise ValueError(f"max_time_s must be positive, got {max_time_s!r}")
        v = self.vehicle
        dt = self.rates.control_dt_s
        n_ticks = int(math.ceil(max_time_s / dt))
        start_h = -v.pose_ned()[0][2]
        ts, ps, quats, truths = [], [], [], []
        status, reason = "timeout", f"controller not done after {max_time_s:.1f} s simulated"
        max_tilt = 0.0
        t0 = time.perf_counter()
        k = 0
        for k in range(n_ticks):
            if k % self._mocap_every == 0:
                s = self.mocap.sample()
                self.last_mocap = s
                ts.append(s.time_s)
                ps.append(s.position_ned_m)
                quats.append(s.quaternion_wxyz)
                truths.append(v.data.qpos[0:3] * _FLIP)
            try:
                out = controller.tick(v.time_s)
                v.set_joint_targets(out.legs_rad, out.grippers_rad)
            except (ValueError, VehicleInputError) as exc:
                status, reason = "refused", f"controller error at t = {v.time_s:.3f} s: {exc}"
                break
            if out.done:
                status, reason = "completed", "controller finished"
                break
            try:
                self._advance(dt)
            except SimulationDiverged as exc:
                status, reason = "diverged", exc.reason
                break
            tilt = v.tilt_rad()
            if tilt > max_tilt:
                max_tilt = tilt
            # Tilt every tick; height and frame contact at the mocap rate (a fall takes longer).
            fell = self._fallen(v, tilt, start_h, full=(k % self._mocap_every == 0))
            if fell:
                status, reason = "fell", fell
                break
            if on_tick is not None:
                on_tick(k, v)
        wall = time.perf_counter() - t0
        s = self.mocap.sample()
        ts.append(s.time_s)
        ps.append(s.position_ned_m)
        quats.append(s.quaternion_wxyz)
        truths.append(v.data.qpos[0:3] * _FLIP)
        q = np.array(quats)
        yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
        return RunLog(status=status, reason=reason, sim_time_s=v.time_s, wall_time_s=wall,
                      mocap_time_s=np.array(ts), mocap_ned_m=np.array(ps), mocap_yaw_rad=yaw,
                      truth_ned_m=np.array(truths), max_tilt_rad=max_tilt, control_ticks=k + 1)

    def _fallen(self, v: MujocoVehicle, tilt: float, start_h: float, full: bool = True) -> str:
        f = self.fall
        if tilt > f.max_tilt_rad:
            return f"fell: body tilted {math.degrees(tilt):.1f} deg (limit {math.degrees(f.max_tilt_rad):.0f}) at t = {v.time_s:.2f} s"
        if not full:
            return ""
        h = float(v.data.qpos[2])
        if h < f.min_height_fraction * start_h:
            return f"fell: body down to {h * 100:.1f} cm (started at {start_h * 100:.1f} cm) at t = {v.time_s:.2f} s"
        if f.frame_contact and v.base_in_contact():
            return f"fell: the frame touched the ground at t = {v.time_s:.2f} s"
        return ""


class ScriptedController:
    """Plays a joint trajectory given as a function of time (s) -> legs (4, 3), for tests."""

    def __init__(self, legs_fn: Callable[[float], np.ndarray], grippers_rad: np.ndarray,
                 duration_s: float):
        self._fn = legs_fn
        self._grips = np.asarray(grippers_rad, dtype=float)
        self._duration = duration_s

    def tick(self, time_s: float) -> ControlOutput:
        return ControlOutput(self._fn(time_s), self._grips, done=time_s >= self._duration - 1e-9)
