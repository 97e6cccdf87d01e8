"""The harnesses' probe of the vehicle's nice agrees with what the OS does."""

import subprocess
import sys

from tests.e2e.vehicle_priority import VEHICLE_NICE, vehicle_args


def test_the_vehicle_is_asked_for_its_nice_exactly_where_the_os_grants_it():
    probe = subprocess.run([sys.executable, "-c", f"import os; os.setpriority(os.PRIO_PROCESS, 0, {VEHICLE_NICE})"],
                           capture_output=True, timeout=30)
    granted = probe.returncode == 0
    assert (vehicle_args() == ("--nice", str(VEHICLE_NICE))) == granted, probe.stderr
    assert vehicle_args() in ((), ("--nice", str(VEHICLE_NICE)))
