"""A command in steps: which gait, how many cycles of which step, and the swing shapes.

:func:`plan_command` checks a :class:`~modes.walk.commands.WalkCommand` or
:class:`~modes.walk.commands.TurnCommand` value by value (a typed error names the bad one) and
turns it into the cycle plan the engine runs: the gait's spec, the step of each cycle (a body
displacement, body frame, and a yaw change), the cycle's length in ticks and the swing shapes
from ``params/gait.toml``. It touches no joints: the engine solves and checks those.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import GaitParams
from modes.errors import GaitAssistError, GaitError
from modes.walk.commands import TurnCommand, WalkCommand
from modes.walk.plan import CyclePlan
from modes.walk.schedule import GAITS, TURN
from modes.walk.swing import SwingShape


@dataclass(frozen=True)
class Geometry:
    """What the plans need of the robot: the standing feet (4, 3), the mount angles (4,), the
    femur, the standing hip pitch, eq. 4's reach ``l`` and the swing's lift cap."""

    feet_stand_m: np.ndarray
    mount_rad: np.ndarray
    femur_m: float
    theta1_init_rad: float
    reach_m: float
    lift_cap: object


@dataclass(frozen=True)
class StepPlan:
    """A command planned: its cycle plan, the number of cycles, ticks per cycle and a summary
    (``what``, ``gait``, ``cycles``, ``cycle_s``, ``step_m``, ``turn_rad``, ``distance_m``,
    ``duration_s``, ``rotor_assist``)."""

    plan: CyclePlan
    cycles: int
    ticks: int
    summary: dict


def plan_command(cmd: WalkCommand | TurnCommand, params: GaitParams, geo: Geometry,
                 min_assist_fraction: float | None) -> StepPlan:
    """Check a command and plan its cycles.

    Raises:
        GaitError: a value out of its range (names it), an unknown gait, not a command.
        GaitAssistError: a gait that needs rotor assist without enough of it declared.
    """
    c = params.common
    if isinstance(cmd, TurnCommand):
        if not math.isfinite(cmd.yaw_rad) or cmd.yaw_rad == 0.0:
            raise GaitError(f"turn: yaw {cmd.yaw_rad!r} rad must be finite and non-zero")
        if not 0.0 < cmd.max_step_rad <= math.radians(30.0):
            raise GaitError("turn: max_step_rad must be in (0, 30 deg]")
        spec, name, gp = TURN, "turn", params.trot
        cycles = max(1, math.ceil(abs(cmd.yaw_rad) / cmd.max_step_rad - 1e-9))
        step, turn = np.zeros(2), cmd.yaw_rad / cycles
        what = f"turn {math.degrees(cmd.yaw_rad):.1f} deg"
        swing_p = SwingShape("lift", gp.lift_height_m, 0.0)
        swing_q = SwingShape("arc", gp.swing_height_m, 0.0)
        distance = 0.0
    elif isinstance(cmd, WalkCommand):
        if cmd.gait not in GAITS:
            raise GaitError(f"unknown gait {cmd.gait!r} (one of {', '.join(GAITS)})")
        if not (math.isfinite(cmd.distance_m) and cmd.distance_m > 0.0):
            raise GaitError(f"walk: distance {cmd.distance_m!r} m must be finite and positive")
        if not math.isfinite(cmd.direction_rad):
            raise GaitError("walk: direction must be finite")
        step_len = c.step_length_m if cmd.step_length_m is None else cmd.step_length_m
        if not (math.isfinite(step_len) and 0.0 < step_len <= 0.5):
            raise GaitError(f"walk: step length {step_len!r} m must be in (0, 0.5]")
        spec, name = GAITS[cmd.gait], cmd.gait
        ra = cmd.rotor_assist
        if not (isinstance(ra, (int, float)) and math.isfinite(ra) and 0.0 <= ra < 1.0):
            raise GaitError(f"walk: rotor assist {ra!r} must be a weight fraction in [0, 1)")
        if spec.needs_rotor_assist and (min_assist_fraction is None or ra < min_assist_fraction - 1e-12):
            raise GaitAssistError(name, float(ra), min_assist_fraction)
        gp = getattr(params, spec.params_name)
        cycles = max(1, math.ceil(cmd.distance_m / step_len - 1e-9))
        u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
        step, turn = u * (cmd.distance_m / cycles), 0.0
        what = f"{name} {cmd.distance_m:.3f} m at {math.degrees(cmd.direction_rad):.1f} deg"
        swing_p, swing_q = swing_shapes(name, spec.params_name, params)
        distance = cmd.distance_m
    else:
        raise GaitError(f"not a gait command: {cmd!r}")
    sf = cmd.speed_fraction
    if not (math.isfinite(sf) and 0.05 <= sf <= 1.5):
        raise GaitError(f"speed fraction {sf!r} must be in [0.05, 1.5]")
    ticks = 2 * max(10, round(gp.cycle_s * c.control_rate_hz / sf / 2))
    plan = CyclePlan(spec, geo.feet_stand_m, geo.mount_rad, step, turn, swing_p, swing_q,
                     geo.femur_m, geo.theta1_init_rad, geo.reach_m, lift_cap=geo.lift_cap)
    dt_s = 1.0 / c.control_rate_hz
    summary = {"what": what, "gait": name, "cycles": cycles, "cycle_s": ticks * dt_s,
               "step_m": float(np.linalg.norm(step)), "turn_rad": turn, "distance_m": distance,
               "duration_s": cycles * ticks * dt_s, "queued": False, "_spec": spec,
               "rotor_assist": float(getattr(cmd, "rotor_assist", 0.0))}
    return StepPlan(plan, cycles, ticks, summary)


def swing_shapes(name: str, params_name: str, params: GaitParams) -> tuple[SwingShape, SwingShape]:
    """The P and Q roles' swing shapes of a walking gait from its params table: the trot's
    lift and arc, the canter's two spirals, the gallop's spiral and arc."""
    gp = getattr(params, params_name)
    squash = getattr(gp, "spiral_squash", 0.0)
    if name == "trot":
        return SwingShape("lift", gp.lift_height_m, 0.0), SwingShape("arc", gp.swing_height_m, 0.0)
    if params_name == "canter":
        shape = SwingShape("spiral", 0.0, squash)
        return shape, shape
    return SwingShape("spiral", 0.0, squash), SwingShape("arc", gp.swing_height_m, 0.0)
