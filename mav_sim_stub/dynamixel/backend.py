"""Where an emulated servo's present position comes from: the seam to the physics.

A :class:`ServoBackend` is asked, whenever a read touches the present-state items, what the
servo's shaft is doing now given its goal and torque state. Two implementations:

* :class:`MotionModelBackend` (the default): a servo-like motion model of its own: the shaft
  moves toward the goal at the model's no-load speed (or the profile velocity) and slows down
  proportionally near it (25 ms time constant), with a proportional load; with torque off it
  stays where it is.
* :class:`JointStateBackend`: present positions are written from outside
  (``set_present_ticks``), e.g. by the real-time runner that steps MuJoCo; the runner reads the
  goals from the emulator (``DynamixelBusEmulator.goal_ticks``) and writes joint states here.

Ticks: 4096 per revolution, 2048 at the centre. Both backends are thread-safe.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

TICKS_PER_RAD = 4096 / (2 * math.pi)

# No-load speed at 12 V (e-manual; same figures as params_data/servo_models.toml), rad/s.
DEFAULT_MAX_SPEED_RAD_S = {
    "MX-28": 55.0 * 2 * math.pi / 60,
    "MX-64": 63.0 * 2 * math.pi / 60,
    "MX-106": 45.0 * 2 * math.pi / 60,
}


@dataclass(frozen=True)
class PresentState:
    """What the shaft is doing: position (ticks), velocity (rad/s), load (fraction, -1..1)."""

    position_ticks: int
    velocity_rad_s: float = 0.0
    load_fraction: float = 0.0


@runtime_checkable
class ServoBackend(Protocol):
    def present(self, servo_id: int, goal_ticks: int, torque_on: bool, now_s: float) -> PresentState:
        """The shaft state of ``servo_id`` at ``now_s`` (monotonic seconds)."""

    def reset(self, servo_id: int, position_ticks: int) -> None:
        """Put the shaft of ``servo_id`` at ``position_ticks`` (at rest)."""


class MotionModelBackend:
    """Speed-limited proportional tracking of the goal: an unloaded position servo.

    Args:
        models_by_id: servo id -> model name, to pick each servo's no-load speed.
        speed_scale: fraction of the no-load speed the shaft reaches (0..1].
        initial_ticks: where every shaft starts (centre by default).
    """

    LOAD_GAIN_PER_TICK = 1.0 / 200.0    # 200 ticks of error ~ full load
    APPROACH_GAIN_1_S = 40.0            # within ~vmax/40 of the goal the shaft slows down

    def __init__(self, models_by_id: Mapping[int, str], speed_scale: float = 1.0,
                 initial_ticks: int = 2048):
        if not 0.0 < speed_scale <= 1.0:
            raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
        self._lock = threading.Lock()
        self._max_ticks_s = {}
        for sid, model in models_by_id.items():
            if model not in DEFAULT_MAX_SPEED_RAD_S:
                raise ValueError(f"servo {sid}: unknown model {model!r}")
            self._max_ticks_s[sid] = DEFAULT_MAX_SPEED_RAD_S[model] * speed_scale * TICKS_PER_RAD
        self._pos = {sid: float(initial_ticks) for sid in models_by_id}
        self._t: dict[int, float | None] = dict.fromkeys(models_by_id)
        self.profile_ticks_s: dict[int, float] = {}

    def reset(self, servo_id: int, position_ticks: int) -> None:
        with self._lock:
            self._pos[servo_id] = float(position_ticks)
            self._t[servo_id] = None

    def set_speed_limit(self, servo_id: int, ticks_s: float | None) -> None:
        """Profile velocity (ticks/s) the servo was told to use; None = no-load speed."""
        with self._lock:
            if ticks_s is None or ticks_s <= 0:
                self.profile_ticks_s.pop(servo_id, None)
            else:
                self.profile_ticks_s[servo_id] = ticks_s

    def present(self, servo_id: int, goal_ticks: int, torque_on: bool, now_s: float) -> PresentState:
        with self._lock:
            pos = self._pos[servo_id]
            last = self._t[servo_id]
            self._t[servo_id] = now_s
            dt = 0.0 if last is None else max(0.0, now_s - last)
            if not torque_on:
                return PresentState(int(round(pos)), 0.0, 0.0)
            vmax = min(self._max_ticks_s[servo_id], self.profile_ticks_s.get(servo_id, math.inf))
            # proportional approach saturated at the speed limit, integrated in <= 1 ms steps
            new = pos
            remaining = min(dt, 1.0)
            while remaining > 0:
                h = min(remaining, 1e-3)
                v = max(-vmax, min(vmax, (goal_ticks - new) * self.APPROACH_GAIN_1_S))
                new += v * h
                remaining -= h
            if abs(goal_ticks - new) < 0.5:
                new = float(goal_ticks)
            self._pos[servo_id] = new
            step = new - pos
            vel = (step / dt) / TICKS_PER_RAD if dt > 0 else 0.0
            load = max(-1.0, min(1.0, (goal_ticks - self._pos[servo_id]) * self.LOAD_GAIN_PER_TICK))
            return PresentState(int(round(self._pos[servo_id])), vel, load)


class JointStateBackend:
    """Present states written from outside (the physics); goals are read from the emulator."""

    def __init__(self, ids, initial_ticks: int = 2048):
        self._lock = threading.Lock()
        self._state = {sid: PresentState(initial_ticks) for sid in ids}

    def set_present_ticks(self, servo_id: int, position_ticks: int, velocity_rad_s: float = 0.0,
                          load_fraction: float = 0.0) -> None:
        """Set what ``servo_id`` reports (ticks, rad/s, fraction -1..1).

        Raises:
            KeyError: for an id this backend does not serve.
            ValueError: for a load outside -1..1 or a non-finite value.
        """
        if servo_id not in self._state:
            raise KeyError(f"no servo {servo_id} on this bus")
        if not (math.isfinite(velocity_rad_s) and math.isfinite(load_fraction)) or abs(load_fraction) > 1.0:
            raise ValueError(f"bad joint state for servo {servo_id}: v={velocity_rad_s}, load={load_fraction}")
        with self._lock:
            self._state[servo_id] = PresentState(int(position_ticks), velocity_rad_s, load_fraction)

    def reset(self, servo_id: int, position_ticks: int) -> None:
        self.set_present_ticks(servo_id, position_ticks)

    def present(self, servo_id: int, goal_ticks: int, torque_on: bool, now_s: float) -> PresentState:
        with self._lock:
            return self._state[servo_id]
