"""The typed errors of the legs' controllers: what the gait engine and the limb planner refuse.

They live here, beside both folders rather than in one of them, because the walking engine
(:mod:`modes.walk`) delegates limb manipulation to :mod:`modes.grasp`, and both raise them:
neither folder may import the other back. Every error is a :class:`ValueError` whose message
says what was asked, what the limit is and which leg and joint it concerns.
"""

from __future__ import annotations


class GaitError(ValueError):
    """A walking (or limb) command the engine refuses."""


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
    """A foot target of the command is unreachable or outside a joint limit.

    ``cause`` is the kinematics error (:class:`modes.walk.kinematics.KinematicsError`) that
    names the leg, and the joint and its limits where one is exceeded."""

    def __init__(self, what: str, cause: ValueError):
        self.cause = cause
        self.leg = getattr(cause, "leg", None)
        super().__init__(f"{what}: {cause}")
