"""The supervisor's grasping side: the grippers' judged states, the grasp's end, carrying.

The leg loop judges each gripper from its servo (:mod:`modes.grasp.detect`) and reports every
change (:class:`GripperChanged`); the supervisor keeps them in ``SupervisorStatus.grippers``
(what the component's telemetry publishes) and says each verdict by STATUSTEXT: holding,
closed on nothing, slipped. A DO_GRIPPER grab is answered by the servo's verdict (no
IN_PROGRESS first: MAVSDK's gripper plugin takes the first ack for the answer): ACCEPTED
holding, FAILED closed on nothing (or slipped, or the servo unread), CANCELLED if the gripper
is opened first. In the air, the carrying leg's gripper losing its object is a
critical report (the supervisor cannot catch it: the legs stay as they are).

Carrying: a leg in manipulation whose gripper holds an object declared with the grasp
(LIMB_MOVE param6) may arm and take off when :func:`carry_problem` finds nothing against it.
"""

from __future__ import annotations

from dataclasses import replace

from foundation.protocol import GripperState, MavResult
from foundation.protocol import SupervisorState as S

from .vocabulary import (
    IN_AIR,
    Ack,
    Decision,
    GripperChanged,
    Pose,
    Report,
    SupervisorStatus,
)

_VERDICTS = {GripperState.HOLDING: 6, GripperState.EMPTY: 4, GripperState.SLIPPED: 4, GripperState.UNKNOWN: 4}


def carrying(s: SupervisorStatus) -> bool:
    """A leg in manipulation holds a declared object (the flight and landing keep its pose)."""
    leg = s.manip_leg
    return leg is not None and s.payload_kg > 0 and s.grippers[leg] == GripperState.HOLDING


def carry_problem(s: SupervisorStatus) -> str | None:
    """Why the held object may not go into the air now, or None.

    Needed: the manipulating leg's gripper holds (as judged from its servo), its object was
    declared (LIMB_MOVE param6) within ``max_payload_kg``, the hover thrust with it within
    ``max_hover_throttle`` of full, every other gripper open, and no limb motion running.
    """
    leg = s.manip_leg
    if leg is None:
        return "no leg in manipulation"
    c = s.config
    if s.motion is not None:
        return f"leg {leg + 1} is still moving ({s.motion.kind})"
    if s.grippers[leg] != GripperState.HOLDING:
        return f"leg {leg + 1} is in manipulation and its gripper does not hold ({s.grippers[leg].name.lower()})"
    if s.payload_kg <= 0:
        return f"leg {leg + 1} holds an object of undeclared mass (grasp with LIMB_MOVE param6 = its kg)"
    if s.payload_kg > c.max_payload_kg:
        return f"declared payload {s.payload_kg:.2f} kg is over the {c.max_payload_kg:.2f} kg limit"
    hover = c.hover_throttle(s.payload_kg)
    if hover > c.max_hover_throttle:
        return (f"with {s.payload_kg:.2f} kg the robot hovers at {hover:.2f} of full thrust, over the FC's "
                f"{c.max_hover_throttle:.4g}")
    others = [i + 1 for i, closed in enumerate(s.grippers_closed) if closed and i != leg]
    others += [i + 1 for i, g in enumerate(s.grippers) if i != leg and g in (GripperState.HOLDING, GripperState.CLOSING)
               and i + 1 not in others]
    if others:
        return f"gripper {sorted(others)} not open (only the carrying leg's may be closed)"
    return None


def gripper_changed(s: SupervisorStatus, ev: GripperChanged) -> Decision:
    """A gripper's judged state changed: keep it, say the verdict, watch the carried object."""
    leg = ev.leg_index
    if not 0 <= leg < len(s.grippers):
        return Decision(s)
    grips = list(s.grippers)
    grips[leg] = ev.state
    was_carrying = carrying(s)
    s = replace(s, grippers=tuple(grips))
    acts: list = []
    if ev.state in _VERDICTS:
        acts.append(Report(f"gripper {leg + 1}: {ev.reason}", _VERDICTS[ev.state]))
    token = s.gripper_tokens[leg]
    if token is not None and ev.state != GripperState.CLOSING:
        # a DO_GRIPPER grab's final ack is what the servo showed
        result = (MavResult.ACCEPTED if ev.state == GripperState.HOLDING
                  else MavResult.CANCELLED if ev.state == GripperState.OPEN else MavResult.FAILED)
        acts.append(Ack(token, result, f"gripper {leg + 1} {ev.reason}"))
        pending = list(s.gripper_tokens)
        pending[leg] = None
        s = replace(s, gripper_tokens=tuple(pending))
    lost = was_carrying and leg == s.manip_leg and ev.state in (GripperState.SLIPPED, GripperState.EMPTY,
                                                                GripperState.OPEN, GripperState.UNKNOWN)
    if lost:
        where = "in flight" if s.state in IN_AIR else "on the ground"
        acts.append(Report(f"{where}: gripper {leg + 1} lost its {s.payload_kg:.2f} kg object ({ev.reason})",
                           2 if s.state in IN_AIR else 4))
        s = replace(s, payload_kg=0.0)
    return Decision(s, tuple(acts))


def landing_pose_of(s: SupervisorStatus) -> Pose:
    """The legs' pose after touchdown: a leg that carried an object down stays in manipulation."""
    return Pose.LIMB if s.manip_leg is not None else Pose.STANCE


def after_disarm_state(s: SupervisorStatus) -> S:
    """On the ground and disarmed: GRASPING while a leg is still in manipulation (it carried
    an object down), else ON_GROUND."""
    return S.GRASPING if s.manip_leg is not None else S.ON_GROUND
