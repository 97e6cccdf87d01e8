"""A command in steps: which gait, how many cycles of which step, and the swing shapes.

:func:`plan_command` checks a :class:`~modes.walk.commands.WalkCommand` or
:class:`~modes.walk.commands.TurnCommand` value by value (a typed error names the bad one) and
turns it into the cycle plans the engine runs: the gait's spec, the step of each cycle (a body
displacement, body frame, and a yaw change), the cycle's length in ticks and the swing shapes
from ``params_data/gait.toml``. It touches no joints: the engine solves and checks those.

A walk of distance D takes whole steps of the step length (``[common] step_length_m``, the
paper's 210 mm, or the command's ``step_length_m``) and then one partial step for what is
left (:func:`whole_steps`), so it plans exactly D: 1 m is four steps of 210 mm and one of
160 mm. The partial step's cycle starts where the last whole step left the feet. A turn in
place takes equal cycles of at most the command's ``max_step_rad``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import GaitParams
from modes.errors import GaitAssistError, GaitError
from modes.walk.commands import TurnCommand, WalkCommand
from modes.walk.equations import canter_segment_start_m
from modes.walk.kinematics import LegKinematics
from modes.walk.plan import CyclePlan, p_axis_leg_for
from modes.walk.schedule import GAITS, TURN, spec_for
from modes.walk.swing import SwingShape


@dataclass(frozen=True)
class Geometry:
    """What the plans need of the robot: the standing feet (4, 3), the mount angles (4,), the
    femur, the standing hip pitch, eq. 4's reach ``l``, the swing's lift cap, and eq. 6's
    segment: its start ``x0`` (m, along the leg from under the hip-pitch axis) and each leg's
    segment middle (4, 2), body frame."""

    feet_stand_m: np.ndarray
    mount_rad: np.ndarray
    femur_m: float
    theta1_init_rad: float
    reach_m: float
    lift_cap: object
    eq6_x0_m: float
    eq6_centre_xy: np.ndarray

    @classmethod
    def of(cls, kin: LegKinematics, feet_stand_m: np.ndarray, theta1_init_rad: float, reach_m: float) -> Geometry:
        """The geometry of legs ``kin`` standing at ``theta1_init_rad``."""
        x0 = canter_segment_start_m(theta1_init_rad, kin.femur_m, kin.tibia_m)
        dirs = np.stack([np.cos(kin.mount_rad), np.sin(kin.mount_rad)], axis=1)
        centre = kin.hip_body_m[:, :2] + (kin.hip_offset_m + 0.5 * x0) * dirs
        return cls(feet_stand_m, kin.mount_rad, kin.femur_m, theta1_init_rad, reach_m, kin.max_lift_m, x0, centre)


@dataclass(frozen=True)
class StepPlan:
    """A command planned: ``plans[0]`` for the first ``full_cycles`` cycles, then
    ``plans[1]`` (if there is one) for the last, partial step; ``cycles`` in all, ``ticks``
    per cycle; and a summary: ``what``, ``gait``, ``cycles``, ``full_steps``, ``step_m`` (a
    whole step), ``partial_step_m`` (0 without one), ``cycle_s``, ``turn_rad``,
    ``distance_m``, ``duration_s``, ``rotor_assist``."""

    plans: tuple[CyclePlan, ...]
    full_cycles: int
    cycles: int
    ticks: int
    summary: dict

    @property
    def plan(self) -> CyclePlan:
        """The first cycle's plan."""
        return self.plans[0]

    def nominal(self, cycle: int) -> CyclePlan:
        """The plan of cycle ``cycle`` (0-based) when nothing corrects it."""
        return self.plans[0] if cycle < self.full_cycles else self.plans[-1]


def whole_steps(distance_m: float, step_m: float) -> tuple[int, float]:
    """How many whole steps of ``step_m`` fit in ``distance_m`` and what is left (m): the
    partial step, 0 when the distance is whole steps to within a nanometre (a distance
    shorter than one step is all partial step)."""
    full = int(math.floor(distance_m / step_m + 1e-9))
    if full == 0:
        return 0, float(distance_m)
    partial = float(distance_m - full * step_m)
    return full, (partial if partial > 1e-9 else 0.0)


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
        full, partial_m = cycles, 0.0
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
        spec, name = spec_for(cmd.gait, params.canter.ground_segment), cmd.gait
        ra = cmd.rotor_assist
        if not (isinstance(ra, (int, float)) and math.isfinite(ra) and 0.0 <= ra < 1.0):
            raise GaitError(f"walk: rotor assist {ra!r} must be a weight fraction in [0, 1)")
        if spec.needs_rotor_assist and (min_assist_fraction is None or ra < min_assist_fraction - 1e-12):
            raise GaitAssistError(name, float(ra), min_assist_fraction)
        gp = getattr(params, spec.params_name)
        u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
        if spec.stance_centre == "eq6":
            step_len = eq6_step_m(u, geo, cmd.step_length_m)
        full, partial_m = whole_steps(cmd.distance_m, step_len)
        cycles = full + int(partial_m > 0.0)
        step, turn = u * (step_len if full else partial_m), 0.0
        what = f"{name} {cmd.distance_m:.3f} m at {math.degrees(cmd.direction_rad):.1f} deg"
        swing_p, swing_q = swing_shapes(name, spec.params_name, params)
        distance = cmd.distance_m
    else:
        raise GaitError(f"not a gait command: {cmd!r}")
    sf = cmd.speed_fraction
    if not (math.isfinite(sf) and 0.05 <= sf <= 1.5):
        raise GaitError(f"speed fraction {sf!r} must be in [0.05, 1.5]")
    ticks = 2 * max(10, round(gp.cycle_s * c.control_rate_hz / sf / 2))
    plans = [CyclePlan(spec, geo.feet_stand_m, geo.mount_rad, step, turn, swing_p, swing_q,
                       geo.femur_m, geo.theta1_init_rad, geo.reach_m, lift_cap=geo.lift_cap,
                       stance_centre_xy=geo.eq6_centre_xy if spec.stance_centre == "eq6" else None,
                       eq4_yaw=getattr(gp, "eq4_yaw", "literal"))]
    if full and partial_m > 0.0:        # the last step: the rest of the distance, from where the feet are
        plans.append(plans[0].replan(u * partial_m, 0.0, plans[0].end_feet()[:, :2]))
    dt_s = 1.0 / c.control_rate_hz
    summary = {"what": what, "gait": name, "cycles": cycles, "full_steps": full,
               "step_m": float(np.linalg.norm(step)), "partial_step_m": partial_m, "cycle_s": ticks * dt_s,
               "turn_rad": turn, "distance_m": distance,
               "duration_s": cycles * ticks * dt_s, "queued": False, "_spec": spec,
               "rotor_assist": float(getattr(cmd, "rotor_assist", 0.0))}
    return StepPlan(tuple(plans), full if full else cycles, cycles, ticks, summary)


def eq6_step_m(u: np.ndarray, geo: Geometry, asked_m: float | None) -> float:
    """A whole step of the paper's canter along ``u``: the one whose share on the axis most
    parallel to ``u`` is eq. 6's whole segment, ``x0 / |u . p|`` (the other axis' share is then
    the middle part of its segment); or the command's own step, if it gives one no longer.

    Raises:
        GaitError: a commanded step longer than the segment allows.
    """
    p_leg = p_axis_leg_for(geo.mount_rad, u)
    along = abs(math.cos(geo.mount_rad[p_leg]) * u[0] + math.sin(geo.mount_rad[p_leg]) * u[1])
    full_m = float(geo.eq6_x0_m / along)
    if asked_m is None:
        return full_m
    if asked_m > full_m + 1e-12:
        raise GaitError(f"walk: step length {asked_m:.3f} m exceeds the paper's canter segment in this "
                        f"direction ({full_m:.3f} m: x0 {geo.eq6_x0_m:.3f} m along the leg)")
    return asked_m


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
