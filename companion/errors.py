"""Error types shared across packages."""

from __future__ import annotations


class MorphoGearError(Exception):
    """Base of the project's own typed errors (links, servos, supervisor, missions)."""


def user_facing_errors() -> tuple[type[BaseException], ...]:
    """Errors the CLI reports as one clear line (exit 2) instead of a traceback."""
    from companion.params import ParamsError
    from modes.walk.kinematics import KinematicsError

    return (MorphoGearError, ParamsError, KinematicsError, OSError)
