"""End to end, real processes, real time: ``morphogear sim`` + ``morphogear companion`` + the
MAVSDK example ``examples/land_and_walk.py``.

What is asserted comes from what the processes wrote, not from their own verdicts: the
companion's session tlog (every frame it routed: the FC's positions and heartbeats, the
companion's STATUSTEXTs) and its joint CSV (the servos' measured angles).
"""

from __future__ import annotations

import csv
import importlib.util
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from foundation.params import load_robot
from morphogear.commands.demo_cmd import free_port, stop_all
from tests import REPO
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(420)
# the companion records the Foxglove view as the demo does (needs [foxglove], and [test]'s reader)
HAS_FOXGLOVE = importlib.util.find_spec("foxglove") is not None and importlib.util.find_spec("mcap_protobuf") is not None


@pytest.fixture(scope="module")
def mission_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("land_and_walk")
    procs = []
    try:
        mcap = ("--mcap", str(out / "logs" / "session.mcap")) if HAS_FOXGLOVE else ()
        procs, connection = start_vehicle(out, free_port(), free_port(socket.SOCK_DGRAM), companion_args=mcap)
        script = subprocess.run([sys.executable, str(REPO / "morphogear" / "examples" / "land_and_walk.py"),
                                 "--connection", connection],
                                capture_output=True, text=True, timeout=360, cwd=REPO)
    finally:
        stop_all(procs)
    return out, script


def _tlog(out: Path):
    path = next((out / "logs").glob("session-*.tlog"))
    mlog = mavutil.mavlink_connection(str(path), robust_parsing=True)
    msgs = []
    while True:
        m = mlog.recv_match()
        if m is None:
            return msgs
        msgs.append(m)


def test_example_mission_completes(mission_run):
    out, script = mission_run
    assert script.returncode == 0, script.stdout[-3000:] + script.stderr[-3000:]
    assert "mission complete: landed and disarmed" in script.stdout


def test_walked_the_commanded_metre_within_10_cm(mission_run):
    out, _ = mission_run
    msgs = _tlog(out)
    texts = [(i, m.text) for i, m in enumerate(msgs)
             if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191]
    start = next(i for i, t in texts if t.startswith("walk trot 1.00 m"))
    done = next(i for i, t in texts if i > start and t == "walk done")
    pos = [(i, m.x, m.y) for i, m in enumerate(msgs)
           if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    before = np.array([(x, y) for i, x, y in pos if start - 200 < i < start][-10:])
    after = np.array([(x, y) for i, x, y in pos if done < i < done + 400][:10])
    assert len(before) >= 5 and len(after) >= 5
    walked = np.linalg.norm(after.mean(axis=0) - before.mean(axis=0))
    assert abs(walked - 1.0) < 0.10, walked


def test_walk_to_corner_reached_both_waypoints_on_the_fc_position(mission_run):
    """The example's corner (WALK_TO 0.21 m east, then 0.21 m north of where it stood): the
    companion says each waypoint was reached by its estimate, and the FC's own position (the
    sim's GPS-like source, not the companion's estimate) moved there within 8 cm."""
    out, _ = mission_run
    msgs = _tlog(out)
    texts, chunks = [], {}          # STATUSTEXTs, their MAVLink 2 chunks (same id) joined
    for i, m in enumerate(msgs):
        if m.get_type() != "STATUSTEXT" or m.get_srcComponent() != 191:
            continue
        if not m.id:
            texts.append((i, m.text))
            continue
        chunks.setdefault(m.id, (i, []))[1].append(m.text)
        if len(m.text.encode()) < 50:
            texts.append((chunks[m.id][0], "".join(chunks.pop(m.id)[1])))
    start = next(i for i, t in texts if t.startswith("walk_to ("))
    dones = [i for i, t in texts if t.startswith("walk_to done: ")]
    assert len(dones) == 2 and not any(t.startswith("walk_to failed") for _, t in texts), texts[-40:]
    assert "on the path from" in next(t for i, t in texts if dones[0] < i < dones[1] and t.startswith("walk_to ("))
    pos = [(i, m.x, m.y) for i, m in enumerate(msgs)
           if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    before = np.array([(x, y) for i, x, y in pos if start - 200 < i < start][-10:]).mean(axis=0)
    for done, want in zip(dones, ((0.0, 0.21), (0.21, 0.21)), strict=True):
        after = np.array([(x, y) for i, x, y in pos if done < i < done + 400][:10])
        assert len(after) >= 5
        assert np.linalg.norm(after.mean(axis=0) - before - want) < 0.08, (after.mean(axis=0) - before, want)


def test_gripper_servo_moved_and_landing_disarmed(mission_run):
    out, _ = mission_run
    robot = load_robot()
    path = next((out / "logs").glob("joints-*.csv"))
    with path.open() as f:
        rows = list(csv.DictReader(f))
    grip = np.array([float(r["right_front_gripper_rad"]) for r in rows])
    assert grip.max() > 0.8 * robot.gripper.closed_rad      # it closed (measured, not commanded)
    assert abs(grip[-1] - robot.gripper.open_rad) < math.radians(3)   # and opened again
    msgs = _tlog(out)
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    armed = [bool(m.base_mode & 128) for m in hb]
    assert any(armed)                     # it flew
    assert not armed[-1]                  # and the last landing ended disarmed
    assert sum(1 for a, b in zip(armed, armed[1:], strict=False) if a and not b) >= 2   # two landings


@pytest.mark.skipif(not HAS_FOXGLOVE, reason="the recording needs the [foxglove] extra and the [test] extra's mcap reader")
def test_the_missions_mcap_holds_the_flight_the_walks_and_the_gripper(mission_run):
    """The companion's recording of the mission (``--mcap``, as ``morphogear demo`` records it):
    every channel of the view, the supervisor's states through the flight and the walks, the body
    about 3 m up (NED: z near -3) during the flight, the gripper told to close, the log's state
    changes in order."""
    from companion import foxglove_view as fv
    from tests.mcap_reading import read_mcap

    out, _ = mission_run
    channels, msgs = read_mcap(out / "logs" / "session.mcap")
    assert set(channels) == set(fv.TOPICS)
    states = [m["state"] for _, m in msgs[fv.TOPIC_STATUS]]
    # ARMING may last less than one of the view's 20 Hz samples, or be skipped (the FC's armed and
    # in-air states can arrive in one telemetry update): the states that last are all there
    assert {"ON_GROUND", "IN_FLIGHT", "LANDING", "WALKING", "GRASPING"} <= set(states), sorted(set(states))
    assert any(m["grippers"][0] == "CLOSING" for _, m in msgs[fv.TOPIC_STATUS])
    body_z = [t.translation.z for _, m in msgs[fv.TOPIC_TF] for t in m.transforms if t.child_frame_id == "body"]
    assert min(body_z) < -2.5 and abs(body_z[-1]) < 0.5, (min(body_z), body_z[-1])
    logged = [m.message for _, m in msgs[fv.TOPIC_LOG] if m.message.startswith("state ")]
    flight, walk = logged.index("state IN_FLIGHT"), logged.index("state WALKING")
    assert flight < walk, logged
    times = [t for _, m in msgs.items() for t, _ in m]
    assert max(times) - min(times) > 30e9          # the whole mission, not its start
