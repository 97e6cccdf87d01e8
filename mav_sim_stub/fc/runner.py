"""Runners that own time: step the physics, the FC and its telemetry at declared rates.

:class:`SimLoop` is the shared core: one call to :meth:`SimLoop.tick` advances the world by one
FC period: ``physics_hz / fc_hz`` physics steps (each followed by the per-physics-step hooks,
where e.g. the servo emulator couples in) and then one FC step. Both rates are declared and
checked to divide (ValueError otherwise). :func:`run_lockstep` drives it as fast as the CPU
allows (deterministic for a seed); :class:`mav_sim_stub.fc.server.RealTimeServer` drives it
against the wall clock and serves MAVLink on sockets.
"""

from __future__ import annotations

from collections.abc import Callable

from foundation.rates import FC_LOOP_HZ, PHYSICS_HZ  # noqa: F401 (re-exported)
from mav_sim_stub.fc.firmware import FlightController
from mav_sim_stub.fc.telemetry import ticks_per_period

PhysicsHook = Callable[[float, float], None]   # (sim time s, dt s) after each physics step


class SimLoop:
    """Physics + FC stepping at declared rates.

    Args:
        fc: the flight controller (its SCHED_LOOP_RATE must equal fc_hz).
        vehicle: the Vehicle it flies (stepped here, not by the FC).
        physics_hz: physics step rate; must be a whole multiple of fc_hz.
        hooks: callables run after every physics step with (time_s, dt_s).

    Raises:
        ValueError: rates that do not divide, or an FC declared at another loop rate.
    """

    def __init__(self, fc: FlightController, vehicle, physics_hz: float = PHYSICS_HZ,
                 hooks: list[PhysicsHook] | None = None):
        self.fc = fc
        self.vehicle = vehicle
        self.physics_hz = float(physics_hz)
        self.fc_hz = fc.loop_hz
        self.substeps = ticks_per_period(self.physics_hz, self.fc_hz, "FC loop vs physics")
        self.physics_dt_s = 1.0 / self.physics_hz
        self.fc_dt_s = 1.0 / self.fc_hz
        self.hooks: list[PhysicsHook] = list(hooks or [])
        self.time_s = 0.0
        self._n = 0

    def add_hook(self, hook: PhysicsHook) -> None:
        self.hooks.append(hook)

    def tick(self) -> None:
        """Advance one FC period: physics substeps with hooks, then the FC step."""
        for _ in range(self.substeps):
            self.vehicle.step(self.physics_dt_s)
            self._n += 1
            self.time_s = self._n * self.physics_dt_s
            for h in self.hooks:
                h(self.time_s, self.physics_dt_s)
        self.fc.step(self.fc_dt_s)


def run_lockstep(loop: SimLoop, duration_s: float, on_tick: Callable[[SimLoop], bool | None] | None = None) -> None:
    """Tick for duration_s of simulated time; stop early when on_tick returns True."""
    n = int(round(duration_s * loop.fc_hz))
    for _ in range(n):
        loop.tick()
        if on_tick is not None and on_tick(loop):
            return
