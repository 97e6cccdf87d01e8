"""The paper's three gaits as data, and the pure functions that turn a gait into foot positions.

A gait is a :class:`GaitSpec`: for each of the two leg axes of the cross (``P``, the axis most
parallel to the walking direction, "front/rear"; ``Q``, the axis most perpendicular to it, "the
support pair") a stance window in the cycle and a swing shape, plus the body's motion over the
cycle as segments. Everything else follows from rigid-body geometry: a stance foot is fixed in
the world, so in the body frame it moves opposite to the body; a swing foot travels from where
its stance ended to where its next stance begins.

* trot (paper eq. 1-4): the front/rear pair stands while the support pair swings forward; then
  the support pair carries the body one step (the hip-yaw sweep about the fixed feet) while the
  front/rear pair is lifted. During the sweep the body rises and falls by the lift the paper's
  eq. 4 gives for the sweep angle (``xi``), so the base is not compressed.
* canter (eq. 5-11): both pairs run a closed loop of a straight ground segment and an Archimedes
  spiral, the pairs half a cycle apart; each pair pushes the body along its own axis, which is
  why the canter zig-zags (the paper's sway). Opposite legs run the loop mirrored.
* gallop: the support pair as in trot, the front/rear pair as in canter; the body moves at a
  constant speed all cycle.
* canter_assisted (beyond the paper, for rotor-assisted walking): the canter's leg schedule and
  spiral swings, but the body moves along the walking direction at a constant speed all cycle
  (the gallop's body segments), so the plan has no zig-zag. With only two feet down, on one
  axis of the cross, the body centre then leaves the line through them by up to half the
  sideways part of a half step (3.7 cm for the 210 mm step walking forward; the paper's canter
  keeps it on that line): on the legs alone it tips onto its swinging feet, so it is meant for
  the rotors holding the attitude, is marked ``needs_rotor_assist``, and the gait engine refuses it unless the
  command declares at least the minimum assist (``params_data/assist.toml``,
  ``straight_canter_min_weight_fraction``).

Body frame FRD; positive yaw is clockwise seen from above. All lengths in metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# ---------------------------------------------------------------------------------------------
# The paper's trot equations


def trot_base_compression_m(theta0_rad: float, reach_m: float) -> float:
    """Paper eq. 1: compression 2 (1 - cos theta0) l of the base by a hip-yaw rotation theta0."""
    return 2.0 * (1.0 - math.cos(theta0_rad)) * reach_m


def trot_lift_angle_rad(theta0_rad: float, theta1_init_rad: float) -> float:
    """Paper eq. 4: xi = arccos((2 cos theta0 - 1) cos theta1_init) - theta1_init.

    The extra hip pitch that makes eq. 2 (the femur's shortened projection) equal eq. 1 (the
    base compression) for l = l_F cos(theta1_init).

    Raises:
        ValueError: if theta0 is so large that no lift angle exists ((2 cos theta0 - 1) < -1).
    """
    c = (2.0 * math.cos(theta0_rad) - 1.0) * math.cos(theta1_init_rad)
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"no trot lift angle for hip yaw {math.degrees(theta0_rad):.1f} deg")
    return math.acos(c) - theta1_init_rad


def trot_body_lift_m(theta0_rad: float, theta1_init_rad: float, femur_m: float) -> float:
    """Height the body rises when the hip pitch grows by xi (eq. 4) with the tibia vertical."""
    xi = trot_lift_angle_rad(theta0_rad, theta1_init_rad)
    return femur_m * (math.sin(theta1_init_rad + xi) - math.sin(theta1_init_rad))


# ---------------------------------------------------------------------------------------------
# Gaits as data


@dataclass(frozen=True)
class AxisRole:
    """What the two legs on one axis of the leg cross do over a cycle (phase in [0, 1))."""

    stance_start: float     # phase at touchdown
    duty: float             # stance fraction of the cycle
    swing: str              # "arc" | "spiral" | "lift" (lift in place, no horizontal travel)


@dataclass(frozen=True)
class BodySegment:
    """Part of the cycle's body motion: ``fraction`` of the step's ``component`` in [start, end)."""

    start: float
    end: float
    component: str          # "all" | "P" | "Q": the whole step or its projection on an axis
    fraction: float
    profile: str            # "linear" | "smooth" (zero speed at both ends)


@dataclass(frozen=True)
class GaitSpec:
    name: str
    p_role: AxisRole        # front/rear pair (axis most parallel to the direction)
    q_role: AxisRole        # support pair (axis most perpendicular)
    body: tuple[BodySegment, ...]
    eq4_lift_segment: int | None   # index of the body segment during which the eq. 4 lift applies
    needs_rotor_assist: bool = False   # statically unstable on the legs alone (see canter_assisted)
    params_key: str | None = None      # which table of gait.toml holds its cycle and swing (default: name)

    @property
    def params_name(self) -> str:
        return self.params_key or self.name

    def handover_phases(self) -> tuple[float, ...]:
        """Phases at which every foot is on the ground: safe points to stop or change gait."""
        pts = []
        for ph in (0.0, 0.5):
            if all(_in_stance(ph, r) or _at_touchdown(ph, r) for r in (self.p_role, self.q_role)):
                pts.append(ph)
        return tuple(pts)


def _in_stance(phase: float, role: AxisRole) -> bool:
    return ((phase - role.stance_start) % 1.0) < role.duty - 1e-12


def _at_touchdown(phase: float, role: AxisRole) -> bool:
    return abs(((phase - role.stance_start) + 0.5) % 1.0 - 0.5) < 1e-12


TROT = GaitSpec(
    name="trot",
    p_role=AxisRole(stance_start=0.0, duty=0.5, swing="lift"),
    q_role=AxisRole(stance_start=0.5, duty=0.5, swing="arc"),
    body=(BodySegment(0.5, 1.0, "all", 1.0, "smooth"),),
    eq4_lift_segment=0,
)
CANTER = GaitSpec(
    name="canter",
    p_role=AxisRole(stance_start=0.0, duty=0.5, swing="spiral"),
    q_role=AxisRole(stance_start=0.5, duty=0.5, swing="spiral"),
    body=(BodySegment(0.0, 0.5, "P", 1.0, "linear"), BodySegment(0.5, 1.0, "Q", 1.0, "linear")),
    eq4_lift_segment=None,
)
GALLOP = GaitSpec(
    name="gallop",
    p_role=AxisRole(stance_start=0.0, duty=0.5, swing="spiral"),
    q_role=AxisRole(stance_start=0.5, duty=0.5, swing="arc"),
    body=(BodySegment(0.0, 0.5, "all", 0.5, "linear"), BodySegment(0.5, 1.0, "all", 0.5, "linear")),
    eq4_lift_segment=1,
)
# The canter's legs with a straight body: rotor-assisted walking only (see the module docstring).
CANTER_ASSISTED = GaitSpec(
    name="canter_assisted",
    p_role=CANTER.p_role,
    q_role=CANTER.q_role,
    body=(BodySegment(0.0, 0.5, "all", 0.5, "linear"), BodySegment(0.5, 1.0, "all", 0.5, "linear")),
    eq4_lift_segment=None,
    needs_rotor_assist=True,
    params_key="canter",
)
# Turning in place: the trot's schedule with the support pair rotating the body about its centre.
TURN = GaitSpec(name="turn", p_role=TROT.p_role, q_role=TROT.q_role, body=TROT.body, eq4_lift_segment=None)

GAITS: dict[str, GaitSpec] = {g.name: g for g in (TROT, CANTER, GALLOP, CANTER_ASSISTED)}


# ---------------------------------------------------------------------------------------------
# A gait applied to a walking direction: the cycle's body motion and the feet


def _profile(u: float, kind: str) -> float:
    u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
    if kind == "linear":
        return u
    return 0.5 - 0.5 * math.cos(math.pi * u)


def _rot2(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class SwingShape:
    kind: str
    height_m: float         # arc / lift height
    squash: float           # spiral vertical squash


class CyclePlan:
    """One gait cycle for one step: foot positions in the body frame as a function of phase.

    Args:
        spec: the gait.
        lift_cap: optional (leg, foot xy, stance z) -> highest lift the leg can reach there;
            a swing never lifts a foot beyond it (the knee's fold limit near the hip).
        start_feet_xy: optional (4, 2) where the feet are at phase 0 (a cycle that follows a
            different one, e.g. after a correction): a leg touching down at phase 0 keeps that
            point for its stance, a leg lifting off at phase 0 swings from it; the others (and
            every later touchdown) are centred on the neutral stance as usual.
        neutral_feet_m: (4, 3) standing foot positions, body frame.
        mount_rad: (4,) leg mount angles (which legs share an axis follows from them).
        step_m: (2,) body displacement per cycle, body frame (x, y); or zero with ``turn_rad``.
        turn_rad: body yaw change per cycle (turning in place), else 0.
        swing: swing shapes for the P and Q roles.
        femur_m, theta1_init_rad, reach_m: geometry for the eq. 4 lift.
    """

    def __init__(self, spec: GaitSpec, neutral_feet_m: np.ndarray, mount_rad: np.ndarray,
                 step_m: np.ndarray, turn_rad: float, swing_p: SwingShape, swing_q: SwingShape,
                 femur_m: float, theta1_init_rad: float, reach_m: float,
                 p_axis_leg: int | None = None,
                 lift_cap: Callable[[int, np.ndarray, float], float] | None = None,
                 start_feet_xy: np.ndarray | None = None):
        self.spec = spec
        self.lift_cap = lift_cap
        self.neutral = np.asarray(neutral_feet_m, dtype=float)
        self.step = np.asarray(step_m, dtype=float).reshape(2)
        self.turn = float(turn_rad)
        n = len(mount_rad)
        dirs = np.stack([np.cos(mount_rad), np.sin(mount_rad)], axis=1)
        # Pair legs by axis: leg 0 and the leg most opposite to it share an axis.
        if p_axis_leg is None:
            if np.linalg.norm(self.step) > 1e-12:
                u = self.step / np.linalg.norm(self.step)
                p_axis_leg = int(np.argmax(np.abs(dirs @ u) + 1e-9 * np.arange(n)[::-1]))
            else:
                p_axis_leg = 0
        pa = dirs[p_axis_leg]
        self.p_axis_leg = p_axis_leg
        self.is_p = np.abs(dirs @ pa) > math.cos(math.radians(45.0))
        self.p_axis = pa
        self.q_axis = np.array([-pa[1], pa[0]])
        self.roles = [spec.p_role if p else spec.q_role for p in self.is_p]
        self.shapes = [swing_p if p else swing_q for p in self.is_p]
        # Body motion segments resolved to vectors.
        self._segs = []
        for seg in spec.body:
            if seg.component == "all":
                vec, rot = self.step * seg.fraction, self.turn * seg.fraction
            else:   # the step's projection on one axis; the turn shared out by duration
                ax = self.p_axis if seg.component == "P" else self.q_axis
                vec = ax * float(ax @ self.step) * seg.fraction
                rot = self.turn * (seg.end - seg.start)
            self._segs.append((seg, vec, rot))
        total = sum((v for _, v, _ in self._segs), np.zeros(2))
        if np.linalg.norm(total - self.step) > 1e-9 or abs(sum(r for *_, r in self._segs) - self.turn) > 1e-12:
            raise ValueError(f"{spec.name}: body segments do not add up to the step")
        self._step_f = (float(self.step[0]), float(self.step[1]))
        self._segs_f = [(sg.start, sg.end - sg.start, sg.profile, float(v[0]), float(v[1]), float(r))
                        for sg, v, r in self._segs]
        # Eq. 4 lift: the support pair sweeps +-half the segment's step about its fixed feet; the
        # hip-yaw deviation at the ends of the sweep is the component across the support axis.
        self.femur_m, self.theta1_init_rad = femur_m, theta1_init_rad
        self.lift_theta0_rad = 0.0
        if spec.eq4_lift_segment is not None:
            _, vec, _ = self._segs[spec.eq4_lift_segment]
            self.lift_theta0_rad = math.atan2(0.5 * abs(float(vec @ self.p_axis)), reach_m)
        self.lift_peak_m = trot_body_lift_m(self.lift_theta0_rad, theta1_init_rad, femur_m)
        # Precompute each leg's world-fixed stance point (relative to the cycle start pose).
        self._w = np.zeros((n, 2))
        for i, role in enumerate(self.roles):
            s, e = role.stance_start, role.stance_start + role.duty
            d_s, psi_s = self.body_pose(s)
            d_e, psi_e = self.body_pose(e)
            d_h, psi_h = 0.5 * (d_s + d_e), 0.5 * (psi_s + psi_e)
            self._w[i] = _rot2(psi_h) @ self.neutral[i, :2] + d_h
        w_nominal = self._w.copy()
        if start_feet_xy is not None:
            for i, role in enumerate(self.roles):
                if abs(role.stance_start) < 1e-12:
                    self._w[i] = np.asarray(start_feet_xy[i], dtype=float)   # landed there at phase 0
        # How far each foot travels over the ground while it swings (world frame): from its
        # stance point to the next cycle's, which is centred on the neutral stance again (a leg
        # that started this cycle off-centre, after a correction or a trim, re-centres).
        self._travel = np.zeros(n)
        for i in range(n):
            w_next = _rot2(self.turn) @ w_nominal[i] + self.step
            self._travel[i] = float(np.linalg.norm(w_next - self._w[i]))
        # Where each swing starts and ends, body frame (periodic: the same every cycle).
        self._lo = [self._stance_xy(i, r.stance_start + r.duty) for i, r in enumerate(self.roles)]
        if start_feet_xy is not None:
            for i, r in enumerate(self.roles):
                if abs((r.stance_start + r.duty) % 1.0) < 1e-12:        # lifts off at phase 0
                    self._lo[i] = np.asarray(start_feet_xy[i], dtype=float)
        # touchdown points from the neutral-centred stance points (a leg landing at phase 1
        # lands where the next, uncorrected cycle would have it)
        self._td = [_rot2(-self.body_pose(r.stance_start)[1]) @ (w_nominal[i] - self.body_pose(r.stance_start)[0])
                    for i, r in enumerate(self.roles)]
        self._neutral_z = [float(z) for z in self.neutral[:, 2]]
        # plain floats for the per-tick path (numpy's per-call cost dominates on 2-vectors)
        self._w_f = [(float(w[0]), float(w[1])) for w in self._w]
        self._lo_f = [(float(v[0]), float(v[1])) for v in self._lo]
        self._td_f = [(float(v[0]), float(v[1])) for v in self._td]

    # ---- body ------------------------------------------------------------------------------

    def body_pose(self, phase: float) -> tuple[np.ndarray, float]:
        """Body displacement (2,) and yaw relative to the pose at phase 0; phase may exceed 1."""
        dx, dy, psi = self._pose(phase)
        return np.array([dx, dy]), psi

    def _pose(self, phase: float) -> tuple[float, float, float]:
        k = math.floor(phase)
        f = phase - k
        sx, sy = self._step_f
        dx, dy, psi = sx * k, sy * k, self.turn * k
        for start, span, profile, vx, vy, rot in self._segs_f:
            w = _profile((f - start) / span, profile)
            dx += vx * w
            dy += vy * w
            psi += rot * w
        return dx, dy, psi

    def body_lift_m(self, phase: float) -> float:
        """Eq. 4 body lift (up positive): the sweep's yaw grows to its peak and back, the body
        rises by the lift eq. 4 gives for the yaw reached, then lowers (paper section IV-A)."""
        if self.spec.eq4_lift_segment is None or self.lift_peak_m == 0.0:
            return 0.0
        seg = self.spec.body[self.spec.eq4_lift_segment]
        f = phase % 1.0
        if not seg.start <= f < seg.end:
            return 0.0
        u = (f - seg.start) / (seg.end - seg.start)
        theta0 = self.lift_theta0_rad * math.sin(math.pi * u)
        return trot_body_lift_m(theta0, self.theta1_init_rad, self.femur_m)

    # ---- feet ------------------------------------------------------------------------------

    def end_feet(self) -> np.ndarray:
        """Foot positions (4, 3) at the end of the cycle (phase 1), body frame. Equal to
        ``feet(0)`` for a periodic plan; differs after a correction (``start_feet_xy``)."""
        out = self.neutral.copy()
        for i, role in enumerate(self.roles):
            if abs((role.stance_start + role.duty) % 1.0) < 1e-12:     # stance ends at phase 1
                out[i, :2] = self._stance_xy(i, role.stance_start + role.duty)
            elif abs(role.stance_start % 1.0) < 1e-12:                  # swing lands at phase 1
                out[i, :2] = self._td[i]
            else:
                raise ValueError(f"{self.spec.name}: leg {i} is mid-stride at the cycle boundary")
        return out

    def _stance_xy(self, i: int, phase_unwrapped: float) -> np.ndarray:
        d, psi = self.body_pose(phase_unwrapped)
        return _rot2(-psi) @ (self._w[i] - d)

    def feet(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        """Foot positions (4, 3) in the body frame and planned contacts (4,) at phase in [0, 1)."""
        phase = phase % 1.0
        rows = []
        contact = []
        lift = self.body_lift_m(phase)
        dx0, dy0, psi0 = self._pose(phase)
        sx, sy = self._step_f
        for i, role in enumerate(self.roles):
            tau = (phase - role.stance_start) % 1.0
            z0 = self._neutral_z[i] + lift
            if tau < role.duty:
                k = math.floor(role.stance_start + tau + 1e-12)   # stance began last cycle: k = 1
                wx, wy = self._w_f[i]
                rx, ry = wx - (dx0 + k * sx), wy - (dy0 + k * sy)
                psi = psi0 + k * self.turn
                if psi:
                    c, s = math.cos(psi), math.sin(psi)
                    rx, ry = c * rx + s * ry, -s * rx + c * ry
                rows.append((rx, ry, z0))
                contact.append(True)
                continue
            sigma = (tau - role.duty) / (1.0 - role.duty)
            (x, y), up = _swing(self.shapes[i], self._lo_f[i], self._td_f[i], sigma, self._travel[i])
            if self.lift_cap is not None:
                up = min(up, self.lift_cap(i, (x, y), z0))
            rows.append((x, y, z0 - up))
            contact.append(up <= 0.0)
        return np.array(rows), np.array(contact)


def _swing(shape: SwingShape, lo: tuple[float, float], td: tuple[float, float], sigma: float,
           travel_m: float) -> tuple[tuple[float, float], float]:
    """Horizontal position (x, y) and height above the stance plane of a swing foot at sigma.

    ``travel_m`` is how far the foot moves over the ground during the swing (the body moves
    under it too); a foot that travels is always lifted, even if it stays put in the body frame.
    """
    s = _profile(sigma, "smooth")
    cx, cy = td[0] - lo[0], td[1] - lo[1]
    chord = math.hypot(cx, cy)
    if shape.kind in ("arc", "lift") or chord < 1e-3:
        height = shape.height_m if shape.kind != "spiral" else 0.5 * shape.squash * travel_m
        if travel_m < 1e-6 and chord < 1e-6:
            height = 0.0
        return (lo[0] + cx * s, lo[1] + cy * s), height * math.sin(math.pi * sigma)
    # Archimedes spiral r = r0 + (r1 - r0) theta / pi from lo (theta = 0) to td (theta = pi),
    # centred on the segment, squashed vertically (the paper's upper part of the loop).
    ex, ey = cx / chord, cy / chord
    half = 0.5 * chord
    k = 0.3
    r0, r1 = half * (1.0 - k), half * (1.0 + k)
    ox, oy = lo[0] + ex * (half - k * half), lo[1] + ey * (half - k * half)
    theta = math.pi * s
    r = r0 + (r1 - r0) * theta / math.pi
    return (ox - ex * r * math.cos(theta), oy - ey * r * math.cos(theta)), shape.squash * r * math.sin(theta)
