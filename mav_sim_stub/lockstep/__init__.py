"""The lockstep runner: the companion's program ticked on the simulated clock against the
MuJoCo world and the FC stub, through an in-process servo bus and in-process MAVLink links
(:mod:`mav_sim_stub.lockstep.runtime`)."""

from .client import LockstepClient, LockstepCommandError
from .runtime import LockstepSim, MocapConfig, RunEnded
from .servo_bus import InProcessServoBus

__all__ = ["InProcessServoBus", "LockstepClient", "LockstepCommandError", "LockstepSim", "MocapConfig",
           "RunEnded"]
