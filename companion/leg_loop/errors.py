"""The leg loop's error: an action the body cannot carry out."""

from __future__ import annotations

from foundation.errors import MorphoGearError


class BodyError(MorphoGearError):
    """An action the body cannot carry out (the reason goes back in the FAILED ack)."""
