"""The FC stub's refusal: a command or mode change it will not carry out, and why.

Raised by the modes, arming and command handlers; :mod:`.commands` turns it into a
COMMAND_ACK with its MAV_RESULT and a STATUSTEXT with its reason, as ArduPilot answers a
refused command.
"""

from __future__ import annotations


class CommandError(Exception):
    """A command refused; carries the MAV_RESULT and the STATUSTEXT reason."""

    def __init__(self, result: int, reason: str):
        super().__init__(reason)
        self.result = result
        self.reason = reason
