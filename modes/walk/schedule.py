"""The gaits as data: which feet are down at each phase of the cycle, and how the body moves.

A gait is a :class:`GaitSpec`. The four legs sit on two axes of a cross; for each axis the
spec gives a stance window in the cycle (phase offset and duty factor) and the shape of the
swing, plus the body's motion over the cycle as segments:

* ``P``: the axis most parallel to the walking direction ("front/rear");
* ``Q``: the axis most perpendicular to it ("the support pair").

This module answers only what the data says (:meth:`AxisRole.in_stance`: is a leg of that
role on the ground at this phase); the trajectories that follow from it are the plans'
(:mod:`modes.walk.stance`, :mod:`modes.walk.swing`, :mod:`modes.walk.plan`).

* trot (paper eq. 1-4): the front/rear pair stands while the support pair swings forward; then
  the support pair carries the body one step (the hip-yaw sweep about the fixed feet) while the
  front/rear pair is lifted in place. During the sweep the body rises and falls by eq. 4's lift.
* canter (eq. 5-10): both pairs run a closed loop of a straight ground segment and an
  Archimedes spiral, the pairs half a cycle apart; each pair pushes the body along its own
  axis, which is why the canter zig-zags (the paper's sway). Opposite legs run the loop
  mirrored. Two ground segments (``params_data/gait.toml [canter] ground_segment``,
  :data:`CANTER_SEGMENTS`): the paper's (:data:`CANTER`, eq. 6: every stance runs along its
  leg within the segment from the fully stretched leg to under the hip, a whole step covering
  it, the body at rest at both ends of each stance: from the stretched leg a constant speed
  would need an infinite knee speed) and the centred one (:data:`CANTER_CENTRED`: the step's
  share centred on the standing foot, the body at a constant speed).
* gallop: the support pair as in trot, the front/rear pair as in canter; the body moves at a
  constant speed all cycle.
* canter_assisted (beyond the paper, for rotor-assisted walking): the canter's leg schedule and
  spiral swings, but the body moves along the walking direction at a constant speed all cycle
  (the gallop's body segments), so the plan has no zig-zag. With only two feet down, on one
  axis of the cross, the body centre then leaves the line through them by up to half the
  sideways part of a half step (3.7 cm for the 210 mm step walking forward; the paper's canter
  keeps it on that line): on the legs alone it tips onto its swinging feet, so it is marked
  ``needs_rotor_assist`` and the gait engine refuses it unless the command declares at least
  the minimum assist (``params_data/assist.toml``, ``straight_canter_min_weight_fraction``).
* turn: the trot's schedule with the support pair rotating the body about its centre.

The walkable gaits' names are :data:`foundation.protocol.GAITS` (the one list, also the wire's
gait index); :data:`GAITS` holds a spec for each, checked at import.
"""

from __future__ import annotations

from dataclasses import dataclass

from foundation.protocol import GAITS as GAIT_NAMES

SWING_KINDS = ("arc", "spiral", "lift")
STANCE_CENTRES = ("neutral", "eq6")
BODY_COMPONENTS = ("all", "P", "Q")
PROFILES = ("linear", "smooth")


@dataclass(frozen=True)
class AxisRole:
    """What the two legs on one axis of the leg cross do over a cycle (phase in [0, 1)).

    ``swing``: ``"arc"`` (a half-sine arc to the next touchdown), ``"spiral"`` (the paper's
    Archimedes spiral) or ``"lift"`` (lifted in place while the other pair carries the body).
    """

    stance_start: float     # phase at touchdown
    duty: float             # stance fraction of the cycle
    swing: str

    def stance_time(self, phase: float) -> float:
        """Phase elapsed since this role's touchdown, in [0, 1): below ``duty`` it stands."""
        return (phase - self.stance_start) % 1.0

    def in_stance(self, phase: float) -> bool:
        """Whether the legs of this role are planned on the ground at ``phase``."""
        return self.stance_time(phase) < self.duty


@dataclass(frozen=True)
class BodySegment:
    """Part of the cycle's body motion: ``fraction`` of the step's ``component`` in [start, end).

    ``component``: ``"all"`` (the whole step) or ``"P"`` / ``"Q"`` (its projection on that
    axis); ``profile``: ``"linear"`` (constant speed) or ``"smooth"`` (a cosine: zero speed at
    both ends)."""

    start: float
    end: float
    component: str
    fraction: float
    profile: str


@dataclass(frozen=True)
class GaitSpec:
    """One gait: the P and Q roles, the body's segments over the cycle, and which segment
    (if any) carries eq. 4's trot lift."""

    name: str
    p_role: AxisRole        # front/rear pair (axis most parallel to the direction)
    q_role: AxisRole        # support pair (axis most perpendicular)
    body: tuple[BodySegment, ...]
    eq4_lift_segment: int | None   # index of the body segment during which the eq. 4 lift applies
    needs_rotor_assist: bool = False   # statically unstable on the legs alone (see canter_assisted)
    params_key: str | None = None      # which table of gait.toml holds its cycle and swing (default: name)
    # where each stance is centred at mid-stance: "neutral" (the standing foot; the step is the
    # command's) or "eq6" (the middle of eq. 6's ground segment along the leg; a whole step
    # covers the segment)
    stance_centre: str = "neutral"

    @property
    def params_name(self) -> str:
        return self.params_key or self.name

    def role(self, is_p: bool) -> AxisRole:
        return self.p_role if is_p else self.q_role


TROT = GaitSpec(
    name="trot",
    p_role=AxisRole(stance_start=0.0, duty=0.5, swing="lift"),
    q_role=AxisRole(stance_start=0.5, duty=0.5, swing="arc"),
    body=(BodySegment(0.5, 1.0, "all", 1.0, "smooth"),),
    eq4_lift_segment=0,
)
# The paper's canter: eq. 6's ground segment, the body at rest at each end of it.
CANTER = GaitSpec(
    name="canter",
    p_role=AxisRole(stance_start=0.0, duty=0.5, swing="spiral"),
    q_role=AxisRole(stance_start=0.5, duty=0.5, swing="spiral"),
    body=(BodySegment(0.0, 0.5, "P", 1.0, "smooth"), BodySegment(0.5, 1.0, "Q", 1.0, "smooth")),
    eq4_lift_segment=None,
    stance_centre="eq6",
)
# The canter with the step's share of each axis centred on the standing foot.
CANTER_CENTRED = GaitSpec(
    name="canter",
    p_role=CANTER.p_role,
    q_role=CANTER.q_role,
    body=(BodySegment(0.0, 0.5, "P", 1.0, "linear"), BodySegment(0.5, 1.0, "Q", 1.0, "linear")),
    eq4_lift_segment=None,
)
CANTER_SEGMENTS = {"paper": CANTER, "centred": CANTER_CENTRED}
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


def check_spec(spec: GaitSpec) -> None:
    """Raise ValueError if a spec is not well formed (kinds, windows, segments)."""
    for role in (spec.p_role, spec.q_role):
        if role.swing not in SWING_KINDS:
            raise ValueError(f"{spec.name}: swing {role.swing!r} is not one of {SWING_KINDS}")
        if not (0.0 <= role.stance_start < 1.0 and 0.0 < role.duty < 1.0):
            raise ValueError(f"{spec.name}: stance window {role.stance_start}, {role.duty} outside [0, 1)")
    for seg in spec.body:
        if seg.component not in BODY_COMPONENTS or seg.profile not in PROFILES:
            raise ValueError(f"{spec.name}: body segment {seg} has an unknown component or profile")
        if not 0.0 <= seg.start < seg.end <= 1.0:
            raise ValueError(f"{spec.name}: body segment [{seg.start}, {seg.end}) outside the cycle")
    if spec.stance_centre not in STANCE_CENTRES:
        raise ValueError(f"{spec.name}: stance centre {spec.stance_centre!r} is not one of {STANCE_CENTRES}")
    if spec.eq4_lift_segment is not None and not 0 <= spec.eq4_lift_segment < len(spec.body):
        raise ValueError(f"{spec.name}: eq4_lift_segment {spec.eq4_lift_segment} is not a body segment")


def _specs_for(names: tuple[str, ...], specs: tuple[GaitSpec, ...]) -> dict[str, GaitSpec]:
    """The specs keyed by name in the protocol's order; every name must have exactly one."""
    by_name = {s.name: s for s in specs}
    if sorted(by_name) != sorted(names) or len(by_name) != len(specs):
        raise RuntimeError(f"gait specs {sorted(by_name)} do not match foundation.protocol.GAITS "
                           f"{sorted(names)}: add or remove a spec with the name")
    for s in specs:
        check_spec(s)
    return {n: by_name[n] for n in names}


# The walkable gaits, keyed (and ordered) by the protocol's one list of gait names.
GAITS: dict[str, GaitSpec] = _specs_for(GAIT_NAMES, (TROT, CANTER, GALLOP, CANTER_ASSISTED))
for _spec in (TURN, CANTER_CENTRED):
    check_spec(_spec)


def spec_for(name: str, ground_segment: str) -> GaitSpec:
    """The spec a walk of gait ``name`` runs: the canter's is the ground segment's
    (:data:`CANTER_SEGMENTS`), every other gait has one.

    Raises:
        KeyError: an unknown gait or ground segment.
    """
    return CANTER_SEGMENTS[ground_segment] if name == "canter" else GAITS[name]
