"""The legs as landing gear on uneven ground: pre-shape, touchdown per leg, yield, level.

:class:`LandingGear` runs one landing at the control rate, from the pose the legs hold when it
begins (the stance, or a limb's hold while it carries an object: that leg keeps its joints):

1. ``preshape``: every landing leg moves (joint space, cosine profile, within the servos'
   speeds) to its landing pose: its stance foot ``foot_drop_m`` lower (per leg, params), so a
   foot over lower ground still reaches it;
2. ``descend``: from ``settle_s`` after the pose is reached, each leg's touchdown is judged from
   its own servos: the measured joints put its foot ``touch_lift_m`` above (body frame) where
   it hung during the settle (its goal less the sag of its own weight), on ``confirm_reads``
   position reads in a row. A leg that touches stops reaching: its goal follows its measured foot, ``press_m``
   below it (led by its speed over ``lead_s``, part of the servo's lag), so it keeps a light contact and
   yields as the body comes down onto the others, no higher than ``max_retract_m`` above its
   stance foot (there it holds and says so); once one leg has touched, those that have not
   reach on at ``extend_m_s`` as far as their joints go, for lower ground: the time the body
   spends on some legs only, which tilts it, is short. A reaching leg's servo lags its goal,
   so its touch is its foot stopping (body frame: moving down at ``stop_speed_m_s`` or less)
   while its goal still goes down;
3. ``level``: once every landing leg touches, or ``after_landed_s`` after the flight
   controller says landed (:meth:`touchdown`: the body settles onto its feet meanwhile, and
   then every leg not stretched to the end of its reach counts as standing), the feet move together in the body frame so that the body ends level
   (the FC's roll and pitch) at its standing height over them, in up to ``passes`` passes until
   the tilt is under ``tolerance``; a foot the levelled pose cannot reach scales the correction
   down, and says how much tilt is left;
4. ``stand``: feet all within ``flat_m`` of their stance positions (flat ground) end on the
   stance pose itself; otherwise the levelled pose is held (:attr:`hold_joints`) until the next
   motion;
5. ``balance`` (uneven ground, no leg holding an object): before the levelled pose is held,
   the feet's loads, judged from each leg's servo position errors (:meth:`foot_loads_n`), are
   evened between the two diagonal pairs by a twist (one pair up, the other down), which the
   body's height and tilt leave open; still tilted on four carrying feet, the body is levelled
   once more (:meth:`_balance`).

What the landing found goes out as :attr:`reports` ((severity, text), MAV_SEVERITY numbers),
never silently: a leg that found no ground within its landing pose, ground beyond a leg's
retraction, a tilt the legs cannot take out, feet whose loads stay uneven. Pure: measured joints and attitude in, goals out,
the time given. Body frame FRD, metres, radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from foundation.grasp_params import LandingParams

INFO, NOTICE, WARNING = 6, 5, 4
LEVEL_SETTLE_S = 0.4            # after a levelling move, before the attitude is read again
LEVEL_SCALES = (1.0, 0.75, 0.5, 0.25, 0.0)
# the servos' sag under load (LandingGear.foot_loads_n): a position servo's torque grows with
# its position error and reaches the stall torque at about this error (the simulated MX servos
# saturate at 3.1 deg, foundation/params_data/sim_robot.toml); the stall torques are the
# joints' servo models' (robot.toml, servo_models.toml)
SERVO_SAG_RAD = math.radians(4.0)
# the load balance on uneven ground (LandingGear._balance)
BALANCE_SETTLE_S = 0.5          # after a twist, before the loads are judged
BALANCE_READ_S = 0.2            # the position reads averaged for it
BALANCE_MOVE_S = 0.2
BALANCE_TOLERANCE = 0.2         # one diagonal pair's loads over the other's, of the weight
BALANCE_GAIN_M = 0.002          # twist per unit of that imbalance (4 mm moves the whole weight
                                # from one diagonal pair to the other in the simulation); each
                                # round after the first takes the stiffness the last one measured
BALANCE_STEP_M = 0.003
BALANCE_ROUNDS = 10
# the longest a landing goes on after the FC said landed: two levelling passes and a full
# balance take about 25 s; past this the gear says where it is stuck and holds the legs there
FINISH_WITHIN_S = 40.0
MIN_FOOT_SHARE = 0.3            # of a quarter of the loads' sum: a foot under it is said to carry little
RELEVELS = 1                    # levelling again on four carrying feet, when still tilted
STOPPED_SHORT = 3.0             # a stretched leg's foot this many touch lifts short of its goal: on the ground


@dataclass(frozen=True)
class LandingResult:
    """How the landing ended: level or not, the tilt left (rad, from the last attitude), flat
    ground (ended on the stance) or not, and which legs found ground."""

    level: bool
    tilt_rad: float
    flat: bool
    touched: tuple[bool, bool, bool, bool]
    text: str


def _blend(q_from: np.ndarray, q_to: np.ndarray, n: int) -> Callable[[int], np.ndarray]:
    def at(k: int) -> np.ndarray:
        s = min(1.0, (k + 1) / n)
        return q_from + (q_to - q_from) * (0.5 - 0.5 * math.cos(math.pi * s))
    return at


def _surrounds(points_xy: np.ndarray, centre=(0.0, 0.0)) -> bool:
    """Whether the feet ``points_xy`` (n, 2) surround ``centre``: it lies inside (or on) their
    convex hull; never for fewer than three."""
    pts = np.asarray(points_xy, dtype=float)
    if len(pts) < 3:
        return False
    c = np.asarray(centre, dtype=float)
    ang = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])
    gaps = np.diff(np.sort(np.concatenate([ang, [ang.min() + 2 * math.pi]])))
    return bool(gaps.max() <= math.pi + 1e-9)       # no half-plane through the centre is empty of feet


def tilt_of(roll_rad: float, pitch_rad: float) -> float:
    """Angle between the body's down axis and the vertical (rad)."""
    c = math.cos(roll_rad) * math.cos(pitch_rad)
    return math.acos(max(-1.0, min(1.0, c)))


def _rot_rp(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Body -> level frame (yaw left out): R = Ry(pitch) Rx(roll), FRD."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return ry @ rx


class LandingGear:
    """One landing (see the module doc).

    Args:
        kin: the legs' kinematics (``modes.walk.kinematics.LegKinematics``: ``fk``, ``ik``).
        params: ``foundation.grasp_params.load_landing()``.
        dt_s: the control period.
        max_speed_rad_s: (4, 3) the joint speeds a move may use.
        start_joints: (4, 3) the goals the legs have as the landing begins.
        base_joints: (4, 3) the pose to stand in at the end on flat ground (the stance, or the
            limb's hold while carrying).
        held_leg: a leg holding an object (it keeps ``base_joints`` throughout), or None.
        joint_stall_nm: (3,) the stall torque of the hip-yaw, hip-pitch and knee servos (N m),
            which the feet's loads are judged by.

    Raises:
        KinematicsError: a landing pose out of the legs' reach or limits (a params problem).
    """

    def __init__(self, kin, params: LandingParams, dt_s: float, max_speed_rad_s: np.ndarray,
                 start_joints: np.ndarray, base_joints: np.ndarray, held_leg: int | None = None, *,
                 joint_stall_nm: tuple[float, float, float]):
        self.kin, self.p, self.dt_s = kin, params, dt_s
        self.joint_stall_nm = np.asarray(joint_stall_nm, dtype=float)
        self.max_speed = np.asarray(max_speed_rad_s, dtype=float)
        self.base_q = np.asarray(base_joints, dtype=float).copy()
        self.base_feet = kin.fk(self.base_q)
        self.held_leg = held_leg
        self.landing = np.array([i != held_leg for i in range(4)])
        feet = self.base_feet.copy()
        feet[self.landing, 2] += np.asarray(params.foot_drop_m)[self.landing]
        self.landing_q = kin.ik(feet)
        self.landing_q[~self.landing] = self.base_q[~self.landing]
        self.landing_feet = kin.fk(self.landing_q)
        self.goals = np.asarray(start_joints, dtype=float).copy()
        self.touched = np.zeros(4, bool)
        self._streak = np.zeros(4, int)
        self._at_limit = np.zeros(4, bool)
        self.phase = "preshape"
        self._move = self._joint_move(self.goals, self.landing_q, params.preshape_s)
        self._k = 0
        self._since: float | None = None        # when the current wait began
        self._pass = 0
        self._level_target: np.ndarray | None = None
        self.hold_joints: np.ndarray | None = None
        self.result: LandingResult | None = None
        self.reports: list[tuple[int, str]] = []
        self._attitude: tuple[float, float] | None = None
        self._first_tilt: float | None = None
        self._baseline: list[np.ndarray] = []
        self._sag = np.zeros(4)
        self._prev: tuple[float, np.ndarray] | None = None     # the last reading's time and feet z
        self._at_reach = np.zeros(4, bool)       # reached as far as its joints go
        self._reaching = np.zeros(4, bool)       # reaching on (another leg touched first)
        self._reach_reads = np.zeros(4, int)
        self._reach_t = np.zeros(4)              # when it reached as far as it goes
        self._reach_hang = np.full(4, np.nan)    # where its foot hung then (body z)
        self._landed_at: float | None = None     # when the FC said landed, while descending
        self._told_landed_at: float | None = None   # when the FC first said landed (any phase)
        self._first_touch_t: float | None = None    # when the first leg touched
        # which feet carry weight by their knee servos' load (the caller keeps it; the body's
        # health reads see each knee every 80 ms or so)
        self.loaded = np.zeros(4, bool)
        self.loads_known = False                 # the caller sets it once every knee has been read
        self._balanced = False
        self._relevels = 0
        self._round = 0
        self._twist = 0.0
        self._last_share: tuple[float, float] | None = None
        self._history: list[tuple[float, float]] = []
        self._reads: list[np.ndarray] = []
        self._end_text = None

    # ---- moves ---------------------------------------------------------------------------

    def _joint_move(self, q_from: np.ndarray, q_to: np.ndarray, at_least_s: float) -> tuple[int, Callable]:
        need_s = float(np.max(np.abs(q_to - q_from) * (math.pi / 2) / self.max_speed))
        n = max(2, math.ceil(max(at_least_s, need_s) / self.dt_s))
        return n, _blend(q_from.copy(), q_to.copy(), n)

    def _step_move(self) -> bool:
        """Advance the running move one tick; True when it has ended."""
        n, fn = self._move
        self.goals = fn(self._k)
        self._k += 1
        return self._k >= n

    def _start_move(self, q_to: np.ndarray, at_least_s: float) -> None:
        self._move = self._joint_move(self.goals, q_to, at_least_s)
        self._k = 0

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def legs_name(self):
        return self.kin.names

    def _say(self, severity: int, text: str) -> None:
        self.reports.append((severity, text))

    # ---- the flight controller's word ----------------------------------------------------

    def touchdown(self, t_s: float, measured_rad: np.ndarray | None) -> None:
        """The FC (or the loaded feet) says landed. Descending, the body settles onto its feet
        for ``after_landed_s`` (no leg reaches on: the body rests on them now); then every leg
        whose knee carries weight (:attr:`loaded`; without loads, every leg not stretched to the
        end of its reach) is taken to stand where it is, and the body is levelled on them. Before the descent (still pre-shaping) a leg is checked once more and
        the body levelled at once. A leg that found no ground is reported."""
        if self._told_landed_at is None:
            self._told_landed_at = t_s
        if self.phase in ("level", "level_settle", "stand", "done"):
            return
        if self.phase == "descend" and self.p.after_landed_s > 0:
            if self._landed_at is None:
                self._landed_at = t_s
            return
        if measured_rad is not None:
            lift = self._lift_m(np.asarray(measured_rad, dtype=float))
            self.touched |= self.landing & (lift >= 0.5 * self.p.touch_lift_m)
        self._begin_level(t_s, measured_rad)

    # ---- the tick --------------------------------------------------------------------------

    def _lift_m(self, measured: np.ndarray) -> np.ndarray:
        """(4,) how far each measured foot is above (body frame) where its goal puts it."""
        return self.kin.fk(self.goals)[:, 2] - self.kin.fk(measured)[:, 2]

    def tick(self, t_s: float, measured_rad: np.ndarray | None, attitude: tuple[float, float] | None) -> np.ndarray:
        """One control period: the goals (4, 3). ``measured_rad``: this tick's fresh joint
        reading or None; ``attitude``: the latest (roll, pitch) from the FC, or None."""
        if attitude is not None:
            self._attitude = attitude
        meas = None if measured_rad is None else np.asarray(measured_rad, dtype=float)
        if self._told_landed_at is not None and self.phase != "done" \
                and t_s - self._told_landed_at > FINISH_WITHIN_S:
            self._give_up()
            return self.goals
        if self.phase == "preshape":
            if self._step_move():
                self.phase, self._since = "settle", t_s
        elif self.phase == "settle":
            if meas is not None:
                self._baseline.append(self._lift_m(meas))
            if t_s - self._since >= self.p.settle_s:
                if self._baseline:
                    # hanging free each foot sags a little below its goal: touchdown is a lift above that
                    self._sag = np.mean(self._baseline, axis=0)
                self.phase = "descend"
                self._say(INFO, "landing: legs pre-shaped, feet "
                          + ", ".join(f"{d * 100:.0f}" for d in self.p.foot_drop_m) + " cm below stance")
        elif self.phase == "descend":
            self._descend(t_s, meas)
            waited = self._landed_at is not None and t_s - self._landed_at >= self.p.after_landed_s
            if meas is not None and (np.all(self.touched[self.landing]) or waited):
                self._begin_level(t_s, meas)
        elif self.phase == "level":
            if self._step_move():
                self.phase, self._since = "level_settle", t_s
        elif self.phase == "level_settle":
            if t_s - self._since >= LEVEL_SETTLE_S and meas is not None:
                self._after_pass(t_s, meas)
        elif self.phase == "stand":
            if self._step_move():
                self.phase = "done"
        elif self.phase in ("balance", "balance_move"):
            self._balance(t_s, meas)
        return self.goals

    def _give_up(self) -> None:
        """The landing has not finished FINISH_WITHIN_S after the FC said landed: said, with
        the phase it is stuck in, and the legs held where their goals are."""
        tilt = tilt_of(*self._attitude) if self._attitude is not None else 0.0
        text = (f"landed, but the landing gear did not finish within {FINISH_WITHIN_S:.0f} s of touchdown "
                f"(stuck in {self.phase}: no fresh joint readings, or a move that does not end); "
                f"holding the legs where they are, tilt {math.degrees(tilt):.1f} deg")
        self._say(WARNING, text)
        self.hold_joints = self.goals.copy()
        self.result = LandingResult(tilt <= self.p.level_tolerance_rad, tilt, False,
                                    tuple(bool(x) for x in self.touched), text)
        self.phase = "done"

    def foot_loads_n(self, measured_rad: np.ndarray, goals_rad: np.ndarray | None = None) -> np.ndarray:
        """(4,) each foot's load (N, the ground pushing it up, body frame) judged from its own
        servos' position errors: a Dynamixel position servo turns its error into torque (its
        P gain reaches the stall torque at about SERVO_SAG_RAD, MX series), so the hip-yaw,
        hip-pitch and knee errors together are the joint torques, and the leg's Jacobian turns
        them into the force at its foot (J^T f = tau). Both the hip pitch and the knee count: a
        stretched leg carries its load along its links, and its knee alone sees little of it."""
        q = np.asarray(measured_rad, dtype=float)
        goals = self.goals if goals_rad is None else np.asarray(goals_rad, dtype=float)
        err = np.clip(q - goals, -SERVO_SAG_RAD, SERVO_SAG_RAD)
        tau = err * (self.joint_stall_nm / SERVO_SAG_RAD)
        f0 = self.kin.fk(q)
        jac = np.zeros((4, 3, 3))
        for j in range(3):
            dq = q.copy()
            dq[:, j] += 1e-6
            jac[:, :, j] = (self.kin.fk(dq) - f0) / 1e-6
        loads = np.zeros(4)
        for i in range(4):
            f = np.linalg.lstsq(jac[i].T, tau[i], rcond=1e-3)[0]
            loads[i] = -f[2]
        return loads

    def _balance(self, t_s: float, meas: np.ndarray | None) -> None:
        """Four position-held feet on uneven ground: the body may rest on a diagonal pair, the
        other two just off the ground or barely carrying (which pair carries is the one thing
        the body's pose does not fix). Each round, the feet's loads are judged from the servos
        (:meth:`foot_loads_n`, averaged over BALANCE_READ_S after the move has settled); while
        one diagonal pair carries more than BALANCE_TOLERANCE of the weight beyond the other's,
        that pair's feet draw up and the other pair's reach down by as much (the twist: the
        body's height and tilt stay), up to BALANCE_ROUNDS rounds. Said either way, with the
        loads."""
        if self.phase == "balance_move":
            if self._step_move():
                self.phase, self._since, self._reads = "balance", t_s, []
            return
        if meas is not None and t_s - self._since >= BALANCE_SETTLE_S - BALANCE_READ_S:
            self._reads.append(meas)
        if t_s - self._since < BALANCE_SETTLE_S or not self._reads:
            return
        loads = self.foot_loads_n(np.mean(self._reads, axis=0))
        total = float(loads.sum())
        diag = (loads[0] + loads[2]) - (loads[1] + loads[3])
        share = diag / total if total > 1e-6 else 0.0
        said = ", ".join(f"{x:.0f}" for x in loads)
        text, level, tilt = self._end_text
        if abs(share) <= BALANCE_TOLERANCE or self._round >= BALANCE_ROUNDS or total <= 1e-6:
            even = abs(share) <= BALANCE_TOLERANCE and total > 1e-6
            light = [i for i in np.flatnonzero(self.landing) if loads[i] < MIN_FOOT_SHARE * total / 4]
            now = tilt_of(*self._attitude) if self._attitude is not None else 0.0
            if even and now > self.p.level_tolerance_rad and self._relevels < RELEVELS:
                # on four carrying feet now, the body still tilted (it rested on a diagonal pair
                # while it was levelled): level it again on all four, then balance again
                self._relevels += 1
                self.touched |= self.landing
                self._pass, self._balanced = 0, False
                self._level_pass(t_s, meas if meas is not None else self._reads[-1])
                return
            if total <= 1e-6:
                text += "; the servos show no load on the feet ("
            elif even and not light:
                text += f"; every foot carries weight (by its servos {said} N"
            elif even:
                text += ("; " + ", ".join(f"leg {i + 1} ({self.kin.names[i]})" for i in light)
                         + f" carries under {MIN_FOOT_SHARE * 100:.0f} % of a foot's share (by the servos {said} N")
            else:
                text += (f"; the feet's loads stay uneven after {self._round} rounds (by their servos "
                         f"{said} N, one diagonal pair {abs(share) * 100:.0f} % of the weight over the other; "
                         "twist mm: pair-1-3 excess % " + " ".join(f"{tw * 1000:+.1f}:{sh * 100:+.0f}"
                                                                 for tw, sh in self._history) + ""
                         )
            text += (f", twisted {self._twist * 1000:+.0f} mm)" if self._round else ")").replace("(, ", "(").replace("()", "")
            self.hold_joints = self.goals.copy()
            self.phase = "done"
            self._say(INFO if level and even and not light and total > 1e-6 else WARNING, text)
            self.result = LandingResult(level, tilt, False, tuple(bool(x) for x in self.touched), text)
            return
        self._round += 1
        gain = BALANCE_GAIN_M
        if self._last_share is not None and abs(self._twist - self._last_share[0]) > 1e-5:
            # the twist's stiffness as measured by the last round (secant), within bounds
            slope = (share - self._last_share[1]) / (self._twist - self._last_share[0])
            gain = float(np.clip(-1.0 / slope, 0.25 * BALANCE_GAIN_M, 4.0 * BALANCE_GAIN_M)) if slope < 0 else gain
        self._last_share = (self._twist, share)
        self._history.append((self._twist, share))
        step = float(np.clip(gain * share, -BALANCE_STEP_M, BALANCE_STEP_M))
        feet = self.kin.fk(self.goals)
        # the twist: the heavier pair up, the lighter down, by as much; a leg at the end of its
        # reach cannot go down, so the heavier pair goes up by both (the body comes down
        # toward the lighter pair's feet), or the lighter down by both
        for up, down in ((1.0, 1.0), (2.0, 0.0), (0.0, 2.0), (0.5, 0.5), (1.0, 0.0), (0.0, 1.0)):
            trial = feet.copy()
            trial[[0, 2], 2] -= step * up             # share > 0: legs 1 and 3 the heavier
            trial[[1, 3], 2] += step * down
            try:
                q = self.kin.ik(trial)
            except ValueError:
                continue
            self._twist += step * 0.5 * (up + down)
            self._start_move(q, BALANCE_MOVE_S)
            self.phase = "balance_move"
            return
        self._round = BALANCE_ROUNDS                 # no reach left to twist: say so next round
        self._since = t_s

    def _descend(self, t_s: float, meas: np.ndarray | None) -> None:
        """Touchdown and yield on a fresh reading; the others reaching on, every tick."""
        feet_goal = self.kin.fk(self.goals)
        if meas is not None:
            lift = self._lift_m(meas) - self._sag
            feet_meas = self.kin.fk(meas)
            dt = None if self._prev is None else t_s - self._prev[0]
            down_m_s = (np.zeros(4) if not dt or dt <= 0 else (feet_meas[:, 2] - self._prev[1]) / dt)
            self._prev = (t_s, feet_meas[:, 2].copy())
            for i in np.flatnonzero(self.landing & ~self.touched):
                if self._at_reach[i]:
                    # at the end of its reach the goal stands still, so the foot stopping says
                    # nothing, and the stretched leg sags otherwise than in the landing pose:
                    # once it has caught up (settle_s), a touch is its foot pushed up from where
                    # it then hangs
                    # (or, caught up, it is still well short of its goal: the ground stopped it)
                    hit = False
                    if t_s - self._reach_t[i] >= self.p.settle_s:
                        if np.isnan(self._reach_hang[i]):
                            self._reach_hang[i] = feet_meas[i, 2]
                        hit = (self._reach_hang[i] - feet_meas[i, 2] >= self.p.touch_lift_m
                               or lift[i] >= STOPPED_SHORT * self.p.touch_lift_m)
                elif self._reaching[i]:
                    # reaching on, the servo lags its goal: a touch is the foot stopping (or
                    # pushed up) while its goal still goes down
                    hit = self._reach_reads[i] >= 2 and down_m_s[i] <= self.p.stop_speed_m_s
                    self._reach_reads[i] += 1
                else:
                    hit = lift[i] >= self.p.touch_lift_m
                self._streak[i] = self._streak[i] + 1 if hit else 0
                if self._streak[i] >= self.p.confirm_reads:
                    self.touched[i] = True
                    self._say(INFO, f"landing: leg {i + 1} ({self.kin.names[i]}) touched "
                              + (f"({-(feet_goal[i, 2] - self.landing_feet[i, 2]) * -100:.1f} cm further down)"
                                 if self._reaching[i] else f"({lift[i] * 1000:.1f} mm pushed up)"))
                    feet_goal[i, 2] = feet_meas[i, 2] + self.p.press_m
            for i in np.flatnonzero(self.landing & self.touched):
                # yield: the goal rides with the measured foot as the body comes down onto it
                # (led by its speed, the servo's lag), pressing lightly
                z = feet_meas[i, 2] + self.p.press_m + min(0.0, down_m_s[i]) * self.p.lead_s
                top = self.base_feet[i, 2] - self.p.max_retract_m
                if z < top:
                    z = top
                    if not self._at_limit[i]:
                        self._at_limit[i] = True
                        self._say(WARNING, f"landing: leg {i + 1} ({self.kin.names[i]}) has retracted "
                                  f"{self.p.max_retract_m * 100:.0f} cm above its stance: ground beyond its "
                                  "reach, holding there")
                feet_goal[i, 2] = z
        if self.touched.any() and self._first_touch_t is None:
            self._first_touch_t = t_s
        if self.touched.any() and self._landed_at is None and t_s - self._first_touch_t >= self.p.reach_after_s:
            # the legs that have not touched reach on for lower ground, as far as they can
            # (not at once: on flat ground the others touch as the body comes down)
            step = self.p.extend_m_s * self.dt_s
            for i in np.flatnonzero(self.landing & ~self.touched & ~self._at_reach):
                trial = feet_goal.copy()
                trial[i, 2] += step
                try:
                    self.kin.ik(trial)
                except ValueError:
                    self._at_reach[i] = True
                    self._reach_t[i] = t_s
                    continue
                feet_goal = trial
                self._reaching[i] = True
        try:
            q = self.kin.ik(feet_goal)
        except ValueError:
            return                  # keep the last goals (a foot at the edge of its reach)
        q[~self.landing] = self.base_q[~self.landing]
        self.goals = q

    # ---- levelling ---------------------------------------------------------------------------

    def _begin_level(self, t_s: float, meas: np.ndarray | None) -> None:
        if self._landed_at is not None:
            # landed and settled: a leg whose knee carries weight stands where it is (the body
            # may have tipped onto it); with no loads to go by, a leg still within its reach
            standing = self.landing & (self.touched | (self.loaded if self.loads_known else ~self._at_reach))
            feet = self.kin.fk(self.goals)
            if standing.any() and not _surrounds(feet[standing, :2]):
                # a body at rest on some feet only if they surround its centre: on fewer it has
                # tipped onto the others (a stretched leg's knee carries little load)
                standing = standing | self.landing
            self.touched |= standing
        untouched = [i for i in np.flatnonzero(self.landing) if not self.touched[i]]
        for i in untouched:
            self._say(WARNING, f"landing: leg {i + 1} ({self.kin.names[i]}) found no ground within its "
                      f"landing pose ({self.p.foot_drop_m[i] * 100:.0f} cm below stance)")
        if self._attitude is not None and self._first_tilt is None:
            self._first_tilt = tilt_of(*self._attitude)
        self._level_pass(t_s, meas)

    def _level_pass(self, t_s: float, meas: np.ndarray | None) -> None:
        self._pass += 1
        support = self.landing & self.touched
        if meas is None or not support.any():
            # no ground found under any leg to level on: the legs that found none go back to
            # their stance (as in _levelled), the rest keep their goals
            target = self.goals.copy()
            back = self.landing & ~self.touched
            target[back] = self.base_q[back]
        else:
            target = self._levelled(meas, support)
        self._level_target = target
        self._start_move(target, self.p.level_s)
        self.phase = "level"

    def _levelled(self, meas: np.ndarray, support: np.ndarray) -> np.ndarray:
        """Joints that keep the support feet where they are on the ground and put the body level
        over them, midway between the highest and the lowest (the legs' travel shared); a leg
        that found no ground goes to the lowest support foot's height. Each leg whose levelled
        foot is out of its reach takes as much of its correction as it can (and the tilt left is
        said)."""
        roll, pitch = self._attitude if self._attitude is not None else (0.0, 0.0)
        feet = self.kin.fk(meas)
        r = _rot_rp(roll, pitch)
        w = feet @ r.T                                  # each foot relative to the body, level frame
        base = self.base_feet
        d = w - base
        shift = np.zeros(3)
        shift[:2] = d[support, :2].mean(axis=0)
        shift[2] = 0.5 * (d[support, 2].max() + d[support, 2].min())
        full = w - shift                                # levelled feet, body frame
        lowest = float(d[support, 2].max() - shift[2])
        for i in np.flatnonzero(self.landing & ~support):
            # no ground within its landing pose: down to the lowest ground found
            full[i] = base[i] + np.array([0.0, 0.0, max(lowest, 0.0)])
        goal_q = self.goals.copy()
        short = []
        for i in np.flatnonzero(self.landing):
            start_foot = feet[i] if support[i] else self.kin.fk(self.goals)[i]
            for scale in LEVEL_SCALES:
                trial = self.kin.fk(self.goals)
                trial[i] = start_foot + (full[i] - start_foot) * scale
                try:
                    goal_q[i] = self.kin.ik(trial)[i]
                except ValueError:
                    continue
                if scale < 1.0:
                    short.append((i, scale))
                break
        if short:
            left = tilt_of(roll, pitch) * (1.0 - min(sc for _, sc in short))
            self._say(WARNING, "landing: the ground is beyond the legs' reach to level the body: "
                      + ", ".join(f"leg {i + 1} levelled {sc * 100:.0f} %" for i, sc in short)
                      + f"; up to about {math.degrees(left):.1f} deg of tilt left")
        if self.held_leg is not None:
            goal_q[self.held_leg] = self.base_q[self.held_leg]
        return goal_q

    def _after_pass(self, t_s: float, meas: np.ndarray) -> None:
        tilt = tilt_of(*self._attitude) if self._attitude is not None else 0.0
        support = self.landing & self.touched
        if tilt > self.p.level_tolerance_rad and self._pass < self.p.level_passes and support.any():
            self._level_pass(t_s, meas)
            return
        feet = self.kin.fk(self._level_target if self._level_target is not None else self.goals)
        off = feet[:, 2] - self.base_feet[:, 2]
        flat = bool(np.all(np.linalg.norm(feet - self.base_feet, axis=1)[self.landing] <= self.p.flat_m))
        level = tilt <= self.p.level_tolerance_rad
        heights = ", ".join("held" if not self.landing[i] else f"{-off[i] * 100:+.1f}" for i in range(4))
        before = f" (from {math.degrees(self._first_tilt):.1f} deg)" if self._first_tilt is not None else ""
        if flat:
            text = f"landed: level on flat ground, tilt {math.degrees(tilt):.1f} deg{before}; standing"
            self._start_move(self.base_q, self.p.level_s)
            self.phase = "stand"
        else:
            text = (f"landed: levelled on uneven ground, tilt {math.degrees(tilt):.1f} deg{before}; "
                    f"feet {heights} cm above their stance height (legs in params order); holding this pose")
            if self.held_leg is None and not self._balanced:
                # four position-held feet on uneven ground: the body may rest on a diagonal
                # pair, the other two just off the ground; balance their loads by the servos
                self._balanced = True
                self._since, self._reads, self._round, self._twist = t_s, [], 0, 0.0
                self._last_share, self._history = None, []
                self.phase = "balance"
            else:
                self.hold_joints = self.goals.copy()
                self.phase = "done"
        if not level:
            text = text.replace("landed: ", f"landed NOT level (over {math.degrees(self.p.level_tolerance_rad):.1f} deg): ", 1)
        if self.phase == "balance":
            self._end_text = (text, level, tilt)
            return
        self._say(INFO if level else WARNING, text)
        self.result = LandingResult(level, tilt, flat, tuple(bool(x) for x in self.touched), text)
