"""Drives the gait engine (``modes.walk.gait``) as a lockstep controller.

:class:`GaitDriver` holds the standing pose for ``settle_s`` (the robot settles on its feet, as
it would after being put down), then gives the engine its walking commands one after another,
each when the engine is standing again, and reports ``done`` once the last one has finished and
the robot stands. The engine is open loop here (it never sees the mocap), which is what the
paper's experiments did.
"""

from __future__ import annotations

import numpy as np

from .lockstep import ControlOutput


class GaitDriver:
    """Lockstep controller around a ``GaitEngine`` and its walking commands.

    ``commands`` is either a list (open loop: run in order) or a callable returning the next
    command or None when done (closed loop: it is asked each time the engine stands again, so
    it can look at the latest mocap pose first).
    """

    def __init__(self, engine, commands, grippers_rad: np.ndarray, settle_s: float = 0.5,
                 after_tick=None):
        """
        Args:
            engine: a ``modes.walk.gait.GaitEngine`` (standing).
            commands: walking commands run in order, or a callable () -> command | None.
            grippers_rad: gripper goals held throughout (4,).
            settle_s: time to stand still before the first command (s, >= 0).
            after_tick: optional callable (engine, output) run after every engine tick (a
                path follower calls ``engine.correct`` from it).

        Raises:
            ValueError: no commands or a negative settle time.
        """
        if not callable(commands) and not commands:
            raise ValueError("GaitDriver needs at least one command")
        if settle_s < 0:
            raise ValueError(f"settle_s must be >= 0, got {settle_s}")
        self.engine = engine
        self._next = commands if callable(commands) else _ListSource(commands)
        self._finished = False
        self._grips = np.asarray(grippers_rad, dtype=float)
        self._settle_s = float(settle_s)
        self._stand = engine.standing_joints()
        self._active = False
        self.summaries: list[dict] = []
        self.walk_start_s: float | None = None
        self.last_output = None
        self._after_tick = after_tick

    def tick(self, time_s: float) -> ControlOutput:
        if time_s < self._settle_s - 1e-9:
            return ControlOutput(self._stand, self._grips)
        if not self._active:
            cmd = None if self._finished else self._next()
            if cmd is None:
                self._finished = True
                return ControlOutput(self._stand, self._grips, done=True)
            self.summaries.append(self.engine.command(cmd))    # GaitError -> run ends as refused
            if self.walk_start_s is None:
                self.walk_start_s = time_s
            self._active = True
        out = self.engine.tick()
        self.last_output = out
        if self._after_tick is not None:
            self._after_tick(self.engine, out)
        if out.state == "standing":
            self._active = False
        return ControlOutput(out.joints_rad, self._grips)


class _ListSource:
    def __init__(self, commands):
        self._items = list(commands)

    def __call__(self):
        return self._items.pop(0) if self._items else None
