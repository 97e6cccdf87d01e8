"""End to end, real processes, real time: pick an object up, carry it 5 m in flight, put it down.

``morphogear sim`` with a 0.3 kg, 5 cm box beside the robot (``--object``) and its world truth
streamed to this test (``--truth``), ``morphogear companion``, and the MAVSDK example
``morphogear/examples/pick_and_place.py``: grasp the box with leg 1 (the command ends once the
gripper's servo shows it holds), take off with it, fly 5 m east, land on the other three legs,
release, bring the leg back and walk away. (The example flies beside an object farther than
1.5 m first; the box stands beside the robot here to keep the test short.)

Asserted from the sim's truth, not from any process's verdict: the box went up with leg 1's
fingers on it, and ended on the ground 5 m east of where it stood, the fingers off it.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys

import pytest

from morphogear.commands.demo_cmd import free_port, stop_all
from tests import REPO
from tests.e2e.vehicle_harness import WorldTruth
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(240)

BOX = "name=box,kind=box,size_m=0.05x0.05x0.05,mass_kg=0.3,friction=0.8,north_m=0.36,east_m=0.36,yaw_deg=45"
CARRY_EAST_M = 5.0
# the landing's miss (tests/e2e/test_land_on_spot.py: 0.3 m) and the heading's turn in flight
# swinging the box on its 0.51 m lever (the grasp point beside the body)
PLACE_LIMIT_M = 0.6


@pytest.fixture(scope="module")
def carried(tmp_path_factory):
    out = tmp_path_factory.mktemp("pick_and_place")
    truth = WorldTruth()
    procs = []
    try:
        procs, connection = start_vehicle(out, free_port(), free_port(socket.SOCK_DGRAM),
                                          sim_args=("--object", BOX, *truth.sim_args))
        start = truth.latest()
        script = subprocess.run([sys.executable, str(REPO / "morphogear" / "examples" / "pick_and_place.py"),
                                 "--connection", connection, "--object-ne", "0.36", "0.36",
                                 "--carry-ne", "0", str(CARRY_EAST_M), "--walk-away-m", "0.21"],
                                capture_output=True, text=True, timeout=200, cwd=REPO)
    finally:
        stop_all(procs)
        truth.close()
    return start, truth, script


def test_the_example_ran_every_step(carried):
    _, _, script = carried
    print(script.stdout)
    assert script.returncode == 0, script.stdout[-4000:] + script.stderr[-3000:]
    assert "holding: take off with it" in script.stdout


def test_the_box_flew_in_leg_1s_fingers(carried):
    _, truth, _ = carried
    track = truth.object_track("box")
    held = dict(truth.held_by("box"))
    high = [(t, d) for t, n, e, d in track if d < -1.0]
    assert high, f"the box never rose 1 m (lowest down {min(d for *_, d in track):.2f} m)"
    assert all(held[t] == (1,) for t, _ in high)


def test_the_box_was_put_down_5_m_east_and_let_go(carried):
    start, truth, _ = carried
    n0, e0, d0 = start["objects"]["box"][:3]
    _, n1, e1, d1 = truth.object_track("box")[-1]
    moved = math.hypot(n1 - n0, e1 - (e0 + CARRY_EAST_M))
    assert moved < PLACE_LIMIT_M, (n1 - n0, e1 - e0)
    assert d1 == pytest.approx(d0, abs=0.01)           # resting on the ground again
    assert truth.held_by("box")[-1][1] == ()           # the fingers let go
