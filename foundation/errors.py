"""Error types shared across packages."""

from __future__ import annotations


class MorphoGearError(Exception):
    """Base of the project's own typed errors (links, servos, supervisor, missions)."""

