"""The simulated vehicle's share of the test machine in the end-to-end tests.

The simulated vehicle (``morphogear sim``: the physics, the FC stub, the emulated servo bus)
stands in for hardware with chips of its own; here it shares two cores with the companion
under test and with ``make test``'s other worker. Starved, its servos go silent for tens of
milliseconds and the companion rightly reports a servo fault that the robot would never see:
a drill then fails on a fault it did not inject. Where the OS allows it (CAP_SYS_NICE, or an
RLIMIT_NICE that reaches it), the tests run the vehicle at ``VEHICLE_NICE``; the companion
runs as a user would run it. Elsewhere the vehicle runs at the caller's nice, as before
(docs/testing.md, "The simulated vehicle's share of the machine").
"""

from __future__ import annotations

import functools
import os
import resource

from morphogear.commands import demo_cmd

VEHICLE_NICE = -5
_CAP_SYS_NICE = 23


def _may_lower_nice_to(nice: int) -> bool:
    if os.getpriority(os.PRIO_PROCESS, 0) <= nice:
        return True
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    if soft == resource.RLIM_INFINITY or 20 - soft <= nice:
        return True
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> _CAP_SYS_NICE & 1)
    except OSError:
        pass
    return False


@functools.cache
def vehicle_args() -> tuple[str, ...]:
    """``morphogear sim``'s arguments for the vehicle's nice (none where the OS refuses it)."""
    return ("--nice", str(VEHICLE_NICE)) if _may_lower_nice_to(VEHICLE_NICE) else ()


def start_vehicle(out, fc_port: int, scripts_port: int, sim_args: tuple[str, ...] = (), **kwargs):
    """:func:`morphogear.commands.demo_cmd.start_vehicle` with the vehicle at its nice."""
    return demo_cmd.start_vehicle(out, fc_port, scripts_port, sim_args=(*vehicle_args(), *sim_args), **kwargs)
