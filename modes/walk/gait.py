"""The gait engine: walking commands in, joint targets for all four legs out, once per tick.

One engine runs every gait of :mod:`modes.walk.gaits` at the control rate (200 Hz by default,
the paper's 5 ms). It is a pure controller: it owns no clock and no I/O; the caller ticks it.

Life of a command::

    standing --command()--> starting --> walking (N cycles) --> stopping --> standing

* ``starting`` / ``stopping`` move the feet between the standing pose and the gait's phase-0
  pose one leg at a time (three feet stay down), on a low arc.
* a command is checked whole before anything moves: every foot target of the start, one cycle
  and the stop must be reachable inside the joint limits, and no joint may need to turn faster
  than its servo can follow (a fraction ``max_joint_speed_margin`` of its no-load speed);
  otherwise a typed error says which leg, joint and limit. Nothing is clipped.
* ``stop()`` finishes at the next hand-over point (all feet down, phase 0 or 0.5) and stands;
  a new command while walking is queued and starts after the same safe hand-over.
* ``halt()`` freezes the joints where they are (a fault); ``stand()`` then returns to the
  standing pose leg by leg.
* ``correct()`` re-plans the next cycle (step shift, heading) at a cycle boundary; ``trim()``
  acts within a cycle: a small planar offset of the body against its feet (a lateral shift
  across the walking direction and a yaw about the body centre), applied to every planned foot
  each tick and moved toward its target no faster than ``trim_rate_*`` (servo speed). At the
  next cycle boundary the trim reached is handed over into the next cycle's plan (it starts
  from where the trimmed feet are and re-centres them), so the trim returns to zero without any
  foot moving and never runs out of reach; ``trim_status`` reports what was handed over.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from foundation.params import LEG_JOINTS, GaitParams, RobotParams
from modes.walk.gaits import GAITS, TURN, CyclePlan, SwingShape
from modes.walk.kinematics import KinematicsError, LegKinematics


class GaitError(ValueError):
    """A walking command the engine refuses."""


class GaitBusyError(GaitError):
    """The engine cannot take this command in its present state."""


class GaitSpeedError(GaitError):
    """The command needs a joint to turn faster than its servo can follow."""

    def __init__(self, leg: str, joint: str, needed_rad_s: float, allowed_rad_s: float, what: str):
        self.leg, self.joint = leg, joint
        self.needed_rad_s, self.allowed_rad_s = needed_rad_s, allowed_rad_s
        super().__init__(
            f"{what}: leg {leg} {joint} would need {needed_rad_s:.2f} rad/s, its servo allows "
            f"{allowed_rad_s:.2f} rad/s; use a longer cycle (lower speed) or a shorter step")


class GaitAssistError(GaitError):
    """The gait needs rotor assist (``GaitSpec.needs_rotor_assist``) and the command does not
    declare enough of it: on the legs alone the plan would tip the body."""

    def __init__(self, gait: str, declared: float, required: float | None):
        self.gait, self.declared, self.required = gait, declared, required
        if required is None:
            why = ("this gait engine was given no minimum rotor-assist fraction "
                   "(params_data/assist.toml straight_canter_min_weight_fraction)")
        else:
            why = (f"the rotors must carry at least {required:.2f} of the weight while it walks, "
                   f"the command declares {declared:.2f}")
        super().__init__(f"{gait} refused: its body moves off the two-foot support line, so it "
                         f"needs rotor assist; {why}")


class GaitReachError(GaitError):
    """A foot target of the command is unreachable or outside a joint limit."""

    def __init__(self, what: str, cause: KinematicsError):
        self.cause = cause
        self.leg = cause.leg
        super().__init__(f"{what}: {cause}")


@dataclass(frozen=True)
class WalkCommand:
    """Walk ``distance_m`` along ``direction_rad`` (body frame, 0 = forward, +pi/2 = right)
    without turning the body. ``speed_fraction`` scales the gait's cadence (1 = default cycle);
    ``step_length_m`` overrides the default step (the last steps are equal and no longer).
    ``rotor_assist`` is the share of the weight the rotors carry during this walk (0 = legs
    alone); a gait that needs assist (``canter_assisted``) is refused below the engine's
    minimum."""

    gait: str = "trot"
    direction_rad: float = 0.0
    distance_m: float = 1.0
    speed_fraction: float = 1.0
    step_length_m: float | None = None
    rotor_assist: float = 0.0


@dataclass(frozen=True)
class TurnCommand:
    """Turn the body in place by ``yaw_rad`` (positive = clockwise seen from above, as NED yaw)."""

    yaw_rad: float
    speed_fraction: float = 1.0
    max_step_rad: float = math.radians(15.0)


@dataclass(frozen=True)
class LimbCommand:
    """Hand one limb to manipulation: move its foot/gripper to ``target_body_m`` (body frame),
    or back to stance with ``None``. Before the first lift the body shifts ``shift_m`` away from
    the limb so its centre of mass sits inside the other three feet's triangle."""

    leg_index: int
    target_body_m: tuple[float, float, float] | None
    speed_fraction: float = 0.5
    shift_m: float = 0.05


@dataclass(frozen=True)
class GaitOutput:
    """What one tick produces."""

    tick: int
    joints_rad: np.ndarray          # (4, 3) targets: hip yaw, hip pitch, knee
    feet_body_m: np.ndarray         # (4, 3) where those joints put the feet, body frame
    contacts: np.ndarray            # (4,) planned stance
    state: str                      # standing | starting | walking | stopping | moving | halted | limb_moving | limb
    gait: str | None
    phase: float                    # gait phase in [0, 1) while walking, else 0
    cycle: int                      # cycles completed of this command
    cycles_total: int
    body_displacement_m: np.ndarray  # (2,) planned, since the command started, start body frame
    body_yaw_rad: float             # planned, since the command started
    distance_total_m: float

    @property
    def distance_done_m(self) -> float:
        return float(np.linalg.norm(self.body_displacement_m))


@dataclass(frozen=True)
class TrimStatus:
    """The within-cycle body trim (see :meth:`GaitEngine.trim`), relative to the walking
    direction: ``lateral_m`` right of it, ``yaw_rad`` clockwise from above."""

    lateral_m: float                # applied this tick, relative to the present cycle's plan
    yaw_rad: float
    target_lateral_m: float
    target_yaw_rad: float
    handed_lateral_m: float         # handed over into the plans at cycle boundaries, this command
    handed_yaw_rad: float
    max_lateral_m: float            # the bounds the present command was checked for (0: none:
    max_yaw_rad: float              # not walking, turning, or no reach to spare)

    @property
    def available(self) -> bool:
        return self.max_lateral_m > 0.0 or self.max_yaw_rad > 0.0

    @property
    def total_lateral_m(self) -> float:
        """Body offset across the walking direction since the command began (handed + now)."""
        return self.handed_lateral_m + self.lateral_m

    @property
    def total_yaw_rad(self) -> float:
        return self.handed_yaw_rad + self.yaw_rad


@dataclass(frozen=True)
class Prepared:
    """A checked command, ready to start (see :meth:`GaitEngine.prepare`)."""

    plan: CyclePlan
    cycles: int
    ticks: int
    start: _Segment
    stop: _Segment
    summary: dict
    trim_error: GaitError | None = None   # why this command cannot take the full trim bounds
    trim_bounds: tuple[float, float] = (0.0, 0.0)   # (lateral m, yaw rad) it was checked for


@dataclass
class _Segment:
    """A stretch of ticks with a foot generator; ``on_tick`` may end it early at a hand-over."""

    state: str
    n_ticks: int
    # k -> (foot targets (4, 3) or None, joint targets (4, 3) or None, contacts (4,))
    fn: Callable[[int], tuple[np.ndarray | None, np.ndarray | None, np.ndarray]]
    gait: str | None = None
    plan: CyclePlan | None = None
    cycles: int = 0
    cycle_ticks: int = 0
    k: int = 0
    base_disp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    base_yaw: float = 0.0
    nominal_step: np.ndarray | None = None
    corrected: bool = False
    trim_error: GaitError | None = None
    trim_bounds: tuple[float, float] = (0.0, 0.0)
    feet_cache: tuple | None = None

    def fresh(self) -> _Segment:
        """A copy at its first tick (a prepared segment may be started more than once)."""
        return dataclasses.replace(self, k=0)


# shares (lateral, yaw) of the engine's trim bounds a command is checked for, in this order: the
# first it takes is its bounds. The lateral trim counters the sway, so its share is given up
# last; the trot's hip yaws sweep close to their limits and leave little for a yaw trim (the
# trot takes (1, 0.25))
TRIM_SHARES = ((1.0, 1.0), (1.0, 0.75), (1.0, 0.5), (1.0, 0.35), (1.0, 0.25), (1.0, 0.0),
               (0.75, 0.0), (0.5, 0.0), (0.25, 0.0))


def _apply_trim(feet: np.ndarray, step: np.ndarray, lateral_m, yaw_rad) -> np.ndarray:
    """Feet (..., 4, 3), body frame, with the body trimmed ``lateral_m`` right of the walking
    direction (``step``'s) and turned ``yaw_rad`` clockwise: the feet go ``lateral_m`` left and
    turn by ``-yaw_rad`` about the body centre. The trims may be arrays broadcasting against
    ``feet[..., 0]``."""
    u = np.asarray(step, dtype=float) / max(float(np.linalg.norm(step)), 1e-12)
    nx, ny = -float(u[1]), float(u[0])
    c, sn = np.cos(yaw_rad), np.sin(yaw_rad)
    out = np.array(feet, dtype=float)
    x, y = out[..., 0].copy(), out[..., 1].copy()
    out[..., 0] = c * x + sn * y - lateral_m * nx
    out[..., 1] = -sn * x + c * y - lateral_m * ny
    return out


class GaitEngine:
    """Runs walking commands at the control rate.

    Args:
        robot: validated robot params (geometry, limits, servo map for speed limits).
        gait: validated gait params; ``gait.common.theta1_init_rad`` sets the standing pose.
        kinematics: optional prebuilt kinematics (else built from ``robot``).
        min_assist_fraction: the least rotor-assist share (of the weight) a gait that needs
            assist may walk with (``params_data/assist.toml`` ``straight_canter_min_weight_fraction``);
            None refuses such gaits outright.
    """

    def __init__(self, robot: RobotParams, gait: GaitParams, kinematics: LegKinematics | None = None,
                 min_assist_fraction: float | None = None):
        if min_assist_fraction is not None and not (math.isfinite(min_assist_fraction)
                                                    and 0.0 <= min_assist_fraction < 1.0):
            raise GaitError(f"min_assist_fraction {min_assist_fraction!r} must be in [0, 1)")
        self.min_assist_fraction = min_assist_fraction
        self.robot = robot
        self.params = gait
        self.kin = kinematics or LegKinematics.from_params(robot)
        c = gait.common
        self.dt_s = 1.0 / c.control_rate_hz
        self.theta1_init_rad = c.theta1_init_rad
        self._q_stand = self.kin.standing_joints(c.theta1_init_rad)
        self.kin.check_limits(self._q_stand)
        self._feet_stand = self.kin.fk(self._q_stand)
        self.max_speed_rad_s = np.array(robot.joint_max_speed_rad_s()) * c.max_joint_speed_margin
        self._reach_m = self.kin.hip_offset_m + self.kin.femur_m * math.cos(c.theta1_init_rad)
        self._tick = 0
        self._segments: list[_Segment] = []
        self._pending: Prepared | None = None
        self._stop_requested = False
        self._halted = False
        self._q = self._q_stand.copy()
        self._feet = self._feet_stand.copy()
        self._contacts = np.ones(4, dtype=bool)
        self._cmd_disp = np.zeros(2)
        self._cmd_yaw = 0.0
        self._cmd_distance = 0.0
        self._cycles_total = 0
        self._limb: tuple[int, np.ndarray] | None = None   # (leg, body shift) while a limb is away
        self._correction: tuple[float, float] | None = None  # (lateral_m, heading_rad), next cycle
        self.max_lateral_m = 0.03
        self.max_heading_rad = math.radians(3.0)
        # within-cycle body trim: bounds (every command is checked for them) and rates (per
        # second; the servo margin left beside the gait's own joint speeds is checked too)
        self.max_trim_lateral_m = 0.03
        self.max_trim_yaw_rad = math.radians(3.0)
        self.trim_rate_lateral_m_s = 0.10
        self.trim_rate_yaw_rad_s = math.radians(10.0)
        self._trim = (0.0, 0.0)
        self._trim_target = (0.0, 0.0)
        self._trim_handed = (0.0, 0.0)
        self._walk_dir: float | None = None
        self.trim_dropped = 0       # hand-overs whose left-over target no longer fit the new cycle
        # the femur-end lift of each leg in the stop transition (the start's is the trot's swing
        # height). One leg lifts at a time; on the square stance the centre of mass then sits on
        # the edge of the other three feet's triangle and the body tips toward the lifted corner
        # until that foot is down again, so a lower lift tips it less (lockstep experiment, ticks,
        # 21 trials: trot 1.89 / 6.73 -> 1.69 / 5.28 cm seed 0, 2.10 / 7.06 -> 1.90 / 5.49 seed 1;
        # 1.5 cm drags the feet: 2.5-3.0 cm RMSE). The start keeps the full lift: lower there, the
        # open-loop trot got worse (5.6 -> 6.7 cm).
        self.stop_lift_m = gait.common.stop_lift_m       # params_data/gait.toml [common]
        self.start_lift_m = gait.common.start_lift_m
        self._hold_q: np.ndarray | None = None
        self._last: GaitOutput = self._output("standing", None, 0.0, 0)

    # ---- queries ----------------------------------------------------------------------------

    def standing_joints(self) -> np.ndarray:
        return self._q_stand.copy()

    def standing_feet(self) -> np.ndarray:
        return self._feet_stand.copy()

    @property
    def status(self) -> GaitOutput:
        return self._last

    @property
    def state(self) -> str:
        return self._last.state

    @property
    def limb_leg(self) -> int | None:
        """The leg away in manipulation, if any."""
        return None if self._limb is None else self._limb[0]

    @property
    def is_standing(self) -> bool:
        return self.state == "standing"

    # ---- commands ---------------------------------------------------------------------------

    def command(self, cmd: WalkCommand | TurnCommand) -> dict:
        """Accept a walk or turn command; returns a summary of the plan.

        From standing it starts at once; while walking it is queued and starts after the next
        safe hand-over. ``command(cmd)`` is ``start(prepare(cmd))``. Raises GaitError (bad
        values), GaitReachError, GaitSpeedError, or GaitBusyError when halted.
        """
        return self.start(self.prepare(cmd))

    def prepare(self, cmd: WalkCommand | TurnCommand) -> Prepared:
        """Plan and check a command without touching the engine's state (safe from another
        thread while the control loop ticks; planning takes milliseconds, ticking microseconds).

        Raises GaitError, GaitReachError or GaitSpeedError.
        """
        plan, cycles, ticks, summary = self._plan(cmd)
        what = summary["what"]
        start = self._transition(self._feet_stand, plan.feet(0.0)[0], what, self.start_lift_m)
        stop = self._transition(plan.feet(0.0)[0], self._feet_stand, what, self.stop_lift_m)
        self._validate(plan, ticks, start, stop, what)
        trim_bounds, trim_error = (0.0, 0.0), None
        if np.any(plan.step):
            cycle_feet = np.array([plan.feet(k / ticks)[0] for k in range(ticks)])
            # the largest share of the engine's trim bounds this command's cycle takes
            for share_l, share_y in TRIM_SHARES:
                bounds = (share_l * self.max_trim_lateral_m, share_y * self.max_trim_yaw_rad)
                err = self._check_trim(cycle_feet, plan.step, what, *bounds)
                if err is None:
                    trim_bounds = bounds
                    break
                trim_error = trim_error or err
        summary["trim_bounds"] = trim_bounds
        return Prepared(plan, cycles, ticks, start, stop, summary, trim_error, trim_bounds)

    def start(self, prepared: Prepared) -> dict:
        """Start a prepared command now (standing) or after the next safe hand-over (walking).

        Raises:
            GaitBusyError: halted, or a limb is away in manipulation.
        """
        if self._halted:
            raise GaitBusyError("halted after a fault: stand() first")
        if self.state in ("limb", "limb_moving"):
            raise GaitBusyError("a limb is in manipulation: return it to stance first")
        summary = dict(prepared.summary)
        if self.state != "standing":
            self._pending = prepared
            self._stop_requested = True
            summary["queued"] = True
            return summary
        p = prepared
        self._begin(p.plan, p.cycles, p.ticks, p.start.fresh(), p.stop.fresh(), summary,
                    trim_error=p.trim_error, trim_bounds=p.trim_bounds)
        return summary

    def stop(self) -> None:
        """Stop walking at the next hand-over point and stand. Harmless when standing."""
        self._pending = None
        if self.state in ("walking", "starting"):
            self._stop_requested = True

    def correct(self, lateral_m: float = 0.0, heading_rad: float = 0.0) -> None:
        """Correct the next gait cycle: shift its step ``lateral_m`` to the right of the walking
        direction and turn the body by ``heading_rad`` over it (path following). Applied at the
        next cycle boundary, where every foot is down; the last correction given wins.

        Raises:
            GaitError: a value beyond +-max_lateral_m / +-max_heading_rad (the bounds the
                command was checked for), or not finite.
        """
        for name, v, lim in (("lateral", lateral_m, self.max_lateral_m), ("heading", heading_rad, self.max_heading_rad)):
            if not math.isfinite(v) or abs(v) > lim + 1e-12:
                raise GaitError(f"correction: {name} {v!r} is outside +-{lim:.4f}")
        self._correction = (float(lateral_m), float(heading_rad))

    def trim(self, lateral_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        """Set the within-cycle body trim target: the body ``lateral_m`` to the right of the
        walking direction and turned ``yaw_rad`` (clockwise from above) about its centre,
        relative to the present cycle's plan. Every planned foot (stance and swing) is moved
        the other way in the body frame each tick, the trim approaching the target by at most
        ``trim_rate_lateral_m_s`` / ``trim_rate_yaw_rad_s``: the stance feet push the body.
        At a cycle boundary the trim reached is handed over (see the module doc) and the
        target is reduced by it, so a controller that sets ``total - handed`` (``trim_status``)
        keeps one body offset across cycles. The last target given wins.

        Raises:
            GaitError: a value beyond +-max_trim_lateral_m / +-max_trim_yaw_rad, or not finite.
            GaitBusyError: not walking (a walk command's cycles), e.g. standing or turning.
            GaitReachError / GaitSpeedError: beyond the share of the bounds this command was
                checked for (``trim_status.max_lateral_m`` / ``max_yaw_rad``; its feet would
                leave the legs' reach or joint limits, or its joints would need more than
                their servos' speed), or a foot of the rest of this cycle would leave reach or
                limits with it (cycles re-planned by a correction or a hand-over are checked
                here, per request). The target is then unchanged; nothing is clipped.
        """
        for name, v, lim in (("lateral", lateral_m, self.max_trim_lateral_m),
                             ("yaw", yaw_rad, self.max_trim_yaw_rad)):
            if not math.isfinite(v) or abs(v) > lim + 1e-12:
                raise GaitError(f"trim: {name} {v!r} is outside +-{lim:.4f}")
        seg = self._segments[0] if self._segments else None
        if seg is None or seg.state != "walking" or not np.any(seg.nominal_step):
            raise GaitBusyError(f"trim: only while walking ({self.state})")
        for v, lim in ((lateral_m, seg.trim_bounds[0]), (yaw_rad, seg.trim_bounds[1])):
            if abs(v) > lim + 1e-12:
                raise seg.trim_error or GaitError("trim: beyond this command's bounds")
        self._check_trim_rest(seg, float(lateral_m), float(yaw_rad))
        self._trim_target = (float(lateral_m), float(yaw_rad))

    @property
    def walk_direction_rad(self) -> float | None:
        """The walking direction (body frame) of the walk command under way, start and stop
        included; None when standing, turning or moving a limb."""
        return self._walk_dir if self.state in ("starting", "walking", "stopping") else None

    @property
    def trim_status(self) -> TrimStatus:
        seg = self._segments[0] if self._segments else None
        walking = seg is not None and seg.state == "walking"
        bounds = seg.trim_bounds if walking else (0.0, 0.0)
        return TrimStatus(*self._trim, *self._trim_target, *self._trim_handed, *bounds)

    def halt(self) -> None:
        """Freeze all joints where they are now (after a fault)."""
        self._halted = True
        self._segments.clear()
        self._pending = None

    def stand(self, from_joints: np.ndarray | None = None) -> None:
        """Return to the standing pose leg by leg, from now or from measured joints (4, 3).

        Raises:
            GaitReachError: if the measured pose cannot be solved (e.g. a joint out of limits).
        """
        if from_joints is not None:
            q = np.asarray(from_joints, dtype=float).reshape(4, 3)
            self._q = q.copy()
            self._feet = self.kin.fk(q)
        self._halted = False
        self._segments.clear()
        self._pending = None
        self._stop_requested = False
        self._limb, self._hold_q = None, None
        moves = self._transition(self._feet, self._feet_stand, "stand")
        moves.state = "moving"
        if moves.n_ticks:
            self._segments.append(moves)
            self._last = self._output("moving", None, 0.0, self._last.cycle)

    def limb(self, cmd: LimbCommand) -> dict:
        """Move one limb as a manipulator (or back to stance); see :class:`LimbCommand`.

        Raises:
            GaitBusyError: walking, halted, or another limb is away.
            GaitError: a bad leg index or target; GaitReachError: the target (or the shifted
            stance of the other legs) is unreachable or outside a joint limit.
        """
        if self._halted:
            raise GaitBusyError("halted after a fault: stand() first")
        if not 0 <= cmd.leg_index < 4:
            raise GaitError(f"limb: leg index {cmd.leg_index!r} must be 0..3")
        if not (math.isfinite(cmd.speed_fraction) and 0.05 <= cmd.speed_fraction <= 1.0):
            raise GaitError(f"limb: speed fraction {cmd.speed_fraction!r} must be in [0.05, 1]")
        if not (math.isfinite(cmd.shift_m) and 0.0 <= cmd.shift_m <= 0.1):
            raise GaitError(f"limb: shift {cmd.shift_m!r} m must be in [0, 0.1]")
        leg, name = cmd.leg_index, self.kin.names[cmd.leg_index]
        idle = self.state in ("standing", "limb") and not self._segments
        if not idle:
            raise GaitBusyError(f"limb: the legs are busy ({self.state}); stop and stand first")
        if self._limb is not None and self._limb[0] != leg:
            raise GaitBusyError(f"limb: leg {self.kin.names[self._limb[0]]} is away; return it first")
        if cmd.target_body_m is None:
            if self._limb is None:
                return {"what": f"limb {name} to stance", "already": True}
            shift = self._limb[1]
            shifted = self._feet_stand.copy()
            shifted[:, :2] += shift
            q_down = self._solve(shifted, f"limb {name} to stance")
            lower = self._blend_leg(self._hold_q, q_down, leg, cmd.speed_fraction, lift_end=True)
            unshift = self._feet_blend(shifted, self._feet_stand, f"limb {name} to stance")
            self._segments = [lower, unshift]
            self._limb, self._hold_q = None, None
            for sgm in self._segments:
                sgm.state = "limb_moving"
            self._last = self._output("limb_moving", None, 0.0, self._last.cycle)
            return {"what": f"limb {name} to stance", "duration_s": self._ticks_s(self._segments)}
        target = np.asarray(cmd.target_body_m, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise GaitError(f"limb: target {cmd.target_body_m!r} must be three finite numbers (m)")
        what = f"limb {name} to {np.round(target, 3).tolist()} m"
        segs = []
        if self._limb is None:
            m = np.array([math.cos(self.kin.mount_rad[leg]), math.sin(self.kin.mount_rad[leg])])
            shift = m * cmd.shift_m        # feet move toward the limb = body away from it
            shifted = self._feet_stand.copy()
            shifted[:, :2] += shift
            q_from = self._solve(shifted, what)
            segs.append(self._feet_blend(self._feet_stand, shifted, what))
        else:
            shift = self._limb[1]
            q_from = self._hold_q
        goal_feet = self.kin.fk(q_from)
        goal_feet[leg] = target
        q_to = self._solve(goal_feet, what)
        segs.append(self._blend_leg(q_from, q_to, leg, cmd.speed_fraction, lift_start=self._limb is None))
        for sgm in segs:
            sgm.state = "limb_moving"
        self._segments = segs
        self._limb, self._hold_q = (leg, shift), q_to
        self._last = self._output("limb_moving", None, 0.0, self._last.cycle)
        return {"what": what, "duration_s": self._ticks_s(segs)}

    def _solve(self, feet: np.ndarray, what: str) -> np.ndarray:
        try:
            return self.kin.ik(feet)
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None

    def _ticks_s(self, segs) -> float:
        return sum(sg.n_ticks for sg in segs) * self.dt_s

    def _blend_leg(self, q_from: np.ndarray, q_to: np.ndarray, leg: int, speed_fraction: float,
                   lift_start: bool = False, lift_end: bool = False) -> _Segment:
        """Move one leg in joint space (cosine profile) within its servos' speeds."""
        delta = np.abs(q_to[leg] - q_from[leg])
        lift = self.params.trot.swing_height_m / self.kin.femur_m if (lift_start or lift_end) else 0.0
        need_s = float(np.max((delta + lift) * (math.pi / 2) / self.max_speed_rad_s[leg]))
        n = max(4, math.ceil(need_s / speed_fraction / self.dt_s))
        others = np.arange(4) != leg

        def fn(k: int):
            s = (k + 1) / n
            w = 0.5 - 0.5 * math.cos(math.pi * s)
            q = q_from.copy()
            q[leg] = q_from[leg] + (q_to[leg] - q_from[leg]) * w
            q[leg, 1] += lift * math.sin(math.pi * s)      # femur raised: the foot clears the ground
            contact = others.copy()
            contact[leg] = lift_end and s >= 1.0
            return None, q, contact

        return _Segment("limb_moving", n, fn)

    def _feet_blend(self, frm: np.ndarray, to: np.ndarray, what: str) -> _Segment:
        """All feet on the ground, moving together (the body shifts over them)."""
        n = max(4, round(self.params.common.transition_s * self.params.common.control_rate_hz))
        self._solve(to, what)

        def fn(k: int):
            w = 0.5 - 0.5 * math.cos(math.pi * (k + 1) / n)
            return frm + (to - frm) * w, None, np.ones(4, dtype=bool)

        return _Segment("limb_moving", n, fn)

    # ---- tick -------------------------------------------------------------------------------

    def tick(self) -> GaitOutput:
        """Advance one control period and return the joint targets.

        Raises:
            GaitReachError: only if a target computed online fails IK (cannot happen for a
                validated plan; kept as a guard, never clipped).
        """
        self._tick += 1
        if self._halted:
            self._last = self._output("halted", None, 0.0, self._last.cycle)
            return self._last
        while self._segments and self._segments[0].k >= self._segments[0].n_ticks:
            done = self._segments.pop(0)
            if done.corrected or (done.state == "walking" and self._trim != (0.0, 0.0)):
                # corrected cycles left the feet elsewhere than planned: stop from there
                # (where the last tick put them: a trim still applied is in them)
                end = self._feet if done.state == "walking" else done.plan.end_feet()
                stop = self._transition(end, self._feet_stand, "stop", self.stop_lift_m)
                stop.state = "stopping"
                if self._segments and self._segments[0].state == "stopping":
                    self._segments.pop(0)
                if stop.n_ticks:
                    self._segments.insert(0, stop)
        if not self._segments:
            if self._pending is not None:
                prepared, self._pending = self._pending, None
                self._stop_requested = False
                self._last = self._output("standing", None, 0.0, self._last.cycle)
                self.start(prepared)
                self._tick -= 1
                return self.tick()
            if self._hold_q is not None:          # a limb is away: hold its pose
                self._q, self._feet = self._hold_q, self.kin.fk(self._hold_q)
                self._contacts = np.arange(4) != self._limb[0]
                self._last = self._output("limb", None, 0.0, self._last.cycle)
                return self._last
            self._q, self._feet = self._q_stand.copy(), self._feet_stand.copy()
            self._contacts = np.ones(4, dtype=bool)
            self._last = self._output("standing", None, 0.0, self._last.cycle)
            return self._last
        seg = self._segments[0]
        if seg.state == "walking" and seg.k > 0 and seg.k % seg.cycle_ticks == 0:
            self._next_cycle(seg)
        feet, q, contacts = seg.fn(seg.k)
        if seg.state == "walking" and feet is not None:
            feet = self._trimmed(seg, feet)
        if q is None:
            try:
                q = self.kin.ik(feet)
            except KinematicsError as exc:
                self.halt()
                raise GaitReachError(f"tick {self._tick}", exc) from exc
        else:
            feet = self.kin.fk(q)
        phase = 0.0
        cycle = self._last.cycle
        if seg.state == "walking":
            cycle, kk = divmod(seg.k, seg.cycle_ticks)
            phase = kk / seg.cycle_ticks
            d, psi = seg.plan.body_pose(phase)
            c, sn = math.cos(seg.base_yaw), math.sin(seg.base_yaw)
            self._cmd_disp = seg.base_disp + np.array([c * d[0] - sn * d[1], sn * d[0] + c * d[1]])
            self._cmd_yaw = seg.base_yaw + psi
        self._q, self._feet, self._contacts = q, feet, contacts
        self._last = self._output(seg.state, seg.gait, phase, cycle)
        if (seg.state == "walking" and self._stop_requested and seg.k > 0
                and seg.k % (seg.cycle_ticks // 2) == 0 and seg.k < seg.n_ticks - 1):
            self._handover(seg, feet)   # this tick's pose has every foot down
        seg.k += 1
        return self._last

    # ---- internals --------------------------------------------------------------------------

    def _output(self, state: str, gait: str | None, phase: float, cycle: int) -> GaitOutput:
        # the arrays are replaced, never mutated, after each tick: no copies needed
        return GaitOutput(tick=self._tick, joints_rad=self._q, feet_body_m=self._feet,
                          contacts=self._contacts, state=state, gait=gait, phase=phase,
                          cycle=cycle, cycles_total=self._cycles_total,
                          body_displacement_m=self._cmd_disp, body_yaw_rad=self._cmd_yaw,
                          distance_total_m=self._cmd_distance)

    def _plan(self, cmd) -> tuple[CyclePlan, int, int, dict]:
        c = self.params.common
        if isinstance(cmd, TurnCommand):
            if not math.isfinite(cmd.yaw_rad) or cmd.yaw_rad == 0.0:
                raise GaitError(f"turn: yaw {cmd.yaw_rad!r} rad must be finite and non-zero")
            if not 0.0 < cmd.max_step_rad <= math.radians(30.0):
                raise GaitError("turn: max_step_rad must be in (0, 30 deg]")
            spec, name, gp = TURN, "turn", self.params.trot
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
            if spec.needs_rotor_assist and (self.min_assist_fraction is None
                                            or ra < self.min_assist_fraction - 1e-12):
                raise GaitAssistError(name, float(ra), self.min_assist_fraction)
            gp = getattr(self.params, spec.params_name)
            cycles = max(1, math.ceil(cmd.distance_m / step_len - 1e-9))
            u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
            step, turn = u * (cmd.distance_m / cycles), 0.0
            what = f"{name} {cmd.distance_m:.3f} m at {math.degrees(cmd.direction_rad):.1f} deg"
            squash = getattr(gp, "spiral_squash", 0.0)
            if name == "trot":
                swing_p = SwingShape("lift", gp.lift_height_m, 0.0)
                swing_q = SwingShape("arc", gp.swing_height_m, 0.0)
            elif spec.params_name == "canter":
                swing_p = swing_q = SwingShape("spiral", 0.0, squash)
            else:
                swing_p = SwingShape("spiral", 0.0, squash)
                swing_q = SwingShape("arc", gp.swing_height_m, 0.0)
            distance = cmd.distance_m
        else:
            raise GaitError(f"not a gait command: {cmd!r}")
        sf = cmd.speed_fraction
        if not (math.isfinite(sf) and 0.05 <= sf <= 1.5):
            raise GaitError(f"speed fraction {sf!r} must be in [0.05, 1.5]")
        ticks = 2 * max(10, round(gp.cycle_s * c.control_rate_hz / sf / 2))
        plan = CyclePlan(spec, self._feet_stand, self.kin.mount_rad, step, turn, swing_p, swing_q,
                         self.kin.femur_m, self.theta1_init_rad, self._reach_m,
                         lift_cap=self.kin.max_lift_m)
        summary = {"what": what, "gait": name, "cycles": cycles, "cycle_s": ticks * self.dt_s,
                   "step_m": float(np.linalg.norm(step)), "turn_rad": turn, "distance_m": distance,
                   "duration_s": cycles * ticks * self.dt_s, "queued": False, "_spec": spec,
                   "rotor_assist": float(getattr(cmd, "rotor_assist", 0.0))}
        return plan, cycles, ticks, summary

    def _transition(self, frm: np.ndarray, to: np.ndarray, what: str, lift_m: float | None = None) -> _Segment:
        """Move the feet that differ between frm and to, one leg at a time (three stay down).

        Each moving leg blends in joint space (cosine profile, so every joint starts and stops
        at rest) with the femur raised on the way to lift the foot clear, by ``lift_m`` at the
        femur's end (None: the trot's swing height).

        Raises:
            GaitReachError: if either end pose cannot be solved.
        """
        c = self.params.common
        leg_ticks = max(4, round(c.transition_s * c.control_rate_hz / 2))
        try:
            q_from, q_to = self.kin.ik(frm), self.kin.ik(to)
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None
        lift_m = self.params.trot.swing_height_m if lift_m is None else lift_m
        if not (math.isfinite(lift_m) and 0.0 <= lift_m <= self.kin.femur_m):
            raise GaitError(f"{what}: transition lift {lift_m!r} m must be in [0, {self.kin.femur_m:.3f}]")
        lift_rad = lift_m / self.kin.femur_m
        movers = [i for i in range(4) if np.linalg.norm(np.asarray(to[i]) - np.asarray(frm[i])) > 5e-4]

        def fn(k: int):
            q = q_from.copy()
            contact = np.ones(4, dtype=bool)
            j, kk = divmod(k, leg_ticks)
            for m in movers[:j]:
                q[m] = q_to[m]
            if j < len(movers):
                m = movers[j]
                s = (kk + 1) / leg_ticks
                w = 0.5 - 0.5 * math.cos(math.pi * s)
                q[m] = q_from[m] + (q_to[m] - q_from[m]) * w
                q[m, 1] += lift_rad * math.sin(math.pi * s)
                contact[m] = s >= 1.0
            return None, q, contact

        return _Segment("transition", leg_ticks * len(movers), fn)

    def _validate(self, plan: CyclePlan, ticks: int, start: _Segment, stop: _Segment, what: str) -> None:
        try:
            cycle = list(self.kin.ik(np.array([plan.feet(k / ticks)[0] for k in range(ticks)])))
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None
        seq = [self._q_stand] + [start.fn(k)[1] for k in range(start.n_ticks)]
        seq += cycle + cycle[:1]      # one whole cycle and the wrap into the next
        seq += [stop.fn(k)[1] for k in range(stop.n_ticks)]
        q = np.array(seq)
        for qq in (q.min(axis=0), q.max(axis=0)):
            try:
                self.kin.check_limits(qq)
            except KinematicsError as exc:
                raise GaitReachError(what, exc) from None
        speed = np.abs(np.diff(q, axis=0)) / self.dt_s
        over = speed > self.max_speed_rad_s[None]
        if np.any(over):
            worst = np.unravel_index(np.argmax(speed / self.max_speed_rad_s[None]), speed.shape)
            _, leg, j = (int(v) for v in worst)
            raise GaitSpeedError(self.kin.names[leg], LEG_JOINTS[j], float(speed[worst]),
                                 float(self.max_speed_rad_s[leg, j]), what)

    def _begin(self, plan, cycles, ticks, start, stop, summary, trim_error=None,
               trim_bounds=(0.0, 0.0)) -> None:
        self._cmd_disp, self._cmd_yaw = np.zeros(2), 0.0
        self._cmd_distance = summary["distance_m"]
        self._cycles_total = cycles
        self._stop_requested = False
        start.state = "starting"
        stop.state = "stopping"
        # cycles * ticks + 1 ticks: the last one is phase 1 (= 0), every foot down again.
        walk = _Segment("walking", cycles * ticks + 1, None, gait=summary["gait"], plan=plan,
                        cycles=cycles, cycle_ticks=ticks, nominal_step=plan.step.copy(),
                        trim_error=trim_error, trim_bounds=trim_bounds)

        def walk_fn(k: int):
            if k == walk.n_ticks - 1:       # the last tick: phase 1, where the cycle ends
                return walk.plan.end_feet(), None, np.ones(4, dtype=bool)
            feet, contacts = walk.plan.feet((k % ticks) / ticks)
            return feet, None, contacts

        walk.fn = walk_fn
        self._correction = None
        self._trim = self._trim_target = self._trim_handed = (0.0, 0.0)
        self._walk_dir = (math.atan2(float(plan.step[1]), float(plan.step[0])) if np.any(plan.step) else None)
        self._segments = [s for s in (start, walk, stop) if s.n_ticks > 0]
        self._last = self._output("starting", summary["gait"], 0.0, 0)

    def _next_cycle(self, seg: _Segment) -> None:
        """At a cycle boundary: book the finished cycle's motion, apply a pending correction."""
        plan = seg.plan
        c, sn = math.cos(seg.base_yaw), math.sin(seg.base_yaw)
        seg.base_disp = seg.base_disp + np.array([c * plan.step[0] - sn * plan.step[1],
                                                  sn * plan.step[0] + c * plan.step[1]])
        seg.base_yaw += plan.turn
        trimmed = self._trim != (0.0, 0.0)
        if seg.k >= seg.n_ticks - 1 or (self._correction is None and not seg.corrected and not trimmed):
            return
        # a corrected plan does not repeat (it started where the last cycle left the feet):
        # every cycle after a correction gets its own plan, from where this one ends
        lateral, heading = self._correction or (0.0, 0.0)
        self._correction = None
        nominal = seg.nominal_step
        u = nominal / max(float(np.linalg.norm(nominal)), 1e-12)
        step = nominal + lateral * np.array([-u[1], u[0]])
        start_xy = self._trimmed(seg, plan.end_feet(), apply=self._trim)[:, :2]
        if trimmed:     # hand the trim over: the new plan starts where the trimmed feet are
            (lat_t, yaw_t), (lat_g, yaw_g), (lat_h, yaw_h) = self._trim, self._trim_target, self._trim_handed
            self._trim_handed = (lat_h + lat_t, yaw_h + yaw_t)
            self._trim_target = (lat_g - lat_t, yaw_g - yaw_t)
            self._trim = (0.0, 0.0)
        seg.plan = CyclePlan(plan.spec, self._feet_stand, self.kin.mount_rad, step, heading,
                             plan.shapes[int(np.flatnonzero(plan.is_p)[0])],
                             plan.shapes[int(np.flatnonzero(~plan.is_p)[0])],
                             self.kin.femur_m, self.theta1_init_rad, self._reach_m,
                             p_axis_leg=plan.p_axis_leg, lift_cap=self.kin.max_lift_m,
                             start_feet_xy=start_xy)
        seg.corrected = True
        if self._trim_target != (0.0, 0.0):
            try:        # the target left over, against the new cycle (the next trim() is checked)
                self._check_trim_rest(seg, *self._trim_target)
            except GaitReachError:
                self._trim_target = (0.0, 0.0)
                self.trim_dropped += 1

    def _trimmed(self, seg: _Segment, feet: np.ndarray, apply: tuple[float, float] | None = None) -> np.ndarray:
        """Feet (4, 3) with a trim applied (``apply``; default: step the engine's trim one
        tick toward its target first, no faster than its rates)."""
        if apply is None:
            # both axes along the straight line to the target, at the binding axis' rate: the
            # trim stays between targets that were checked (trim()), never at a mix of them
            (lat, yaw), (lat_g, yaw_g) = self._trim, self._trim_target
            d_lat, d_yaw = lat_g - lat, yaw_g - yaw
            share = 1.0
            if abs(d_lat) > 0.0:
                share = min(share, self.trim_rate_lateral_m_s * self.dt_s / abs(d_lat))
            if abs(d_yaw) > 0.0:
                share = min(share, self.trim_rate_yaw_rad_s * self.dt_s / abs(d_yaw))
            self._trim = apply = (lat_g, yaw_g) if share >= 1.0 else (lat + share * d_lat, yaw + share * d_yaw)
        if apply == (0.0, 0.0):
            return feet
        return _apply_trim(feet, seg.nominal_step, *apply)

    def _cycle_feet(self, seg: _Segment) -> np.ndarray:
        """The present cycle's planned feet (ticks + 1, 4, 3), phase 0 to 1 (cached per plan)."""
        if seg.feet_cache is None or seg.feet_cache[0] is not seg.plan:
            n = seg.cycle_ticks
            feet = np.array([seg.plan.feet(k / n)[0] for k in range(n)] + [seg.plan.end_feet()])
            seg.feet_cache = (seg.plan, feet)
        return seg.feet_cache[1]

    def _check_trim_rest(self, seg: _Segment, lateral_m: float, yaw_rad: float) -> None:
        """Raise GaitReachError if the trim would put a foot of the rest of this cycle out of
        reach or a joint out of its limits (corrected cycles are planned online: the check of
        the command covered the nominal cycle only)."""
        kk = seg.k % seg.cycle_ticks if seg.k < seg.n_ticks - 1 else seg.cycle_ticks
        rest = self._cycle_feet(seg)[kk:]
        try:
            self.kin.ik(_apply_trim(rest, seg.nominal_step, lateral_m, yaw_rad))
        except KinematicsError as exc:
            raise GaitReachError(f"trim {lateral_m * 100:+.2f} cm / {math.degrees(yaw_rad):+.2f} deg", exc) from None

    def _check_trim(self, feet: np.ndarray, step: np.ndarray, what: str, L: float, Y: float) -> GaitError | None:
        """Whether a cycle of this plan takes trims up to (L, Y): every foot target inside reach
        and limits with the trim at each corner of the bounds, and the joints within their
        servos' speed with the trim sweeping between the bounds at its full rates. Returns the
        error (kept for :meth:`trim` to raise) or None. ``feet``: the cycle's (ticks, 4, 3)."""
        ticks = len(feet)
        t = np.arange(ticks) * self.dt_s

        def tri(amp, rate):     # a triangle wave between the bounds at the full rate
            if amp <= 0.0 or rate <= 0.0:
                return np.zeros(ticks)
            x = (t / (4.0 * amp / rate)) % 1.0
            return amp * np.where(x < 0.5, 4.0 * x - 1.0, 3.0 - 4.0 * x)

        cases = [(np.full(ticks, a), np.full(ticks, b)) for a, b in ((L, Y), (-L, -Y), (L, -Y), (-L, Y))]
        cases.append((tri(L, self.trim_rate_lateral_m_s), tri(Y, self.trim_rate_yaw_rad_s)))
        for i, (lat, yaw) in enumerate(cases):
            try:
                q = self.kin.ik(_apply_trim(feet, step, lat[:, None], yaw[:, None]))
            except KinematicsError as exc:
                return GaitReachError(f"{what}: trim +-{L * 100:.1f} cm / +-{math.degrees(Y):.1f} deg", exc)
            if i == len(cases) - 1:
                speed = np.abs(np.diff(q, axis=0)) / self.dt_s
                ratio = speed / self.max_speed_rad_s[None]
                if np.any(ratio > 1.0):
                    _, leg, j = (int(v) for v in np.unravel_index(np.argmax(ratio), ratio.shape))
                    return GaitSpeedError(self.kin.names[leg], LEG_JOINTS[j], float(np.max(speed[:, leg, j])),
                                          float(self.max_speed_rad_s[leg, j]), f"{what}: trim at full rate")
        return None

    def _handover(self, seg: _Segment, feet: np.ndarray) -> None:
        """Leave the walking segment at a hand-over point and stand from where the feet are."""
        self._segments.clear()
        stop = self._transition(feet, self._feet_stand, "stop", self.stop_lift_m)
        stop.state = "stopping"
        if stop.n_ticks:
            self._segments.append(stop)
        self._stop_requested = False
