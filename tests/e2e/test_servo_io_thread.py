"""The servo bus on an I/O thread (``morphogear companion --servo-io thread``), end to end:
``morphogear sim`` and ``morphogear companion`` as processes, the official dynamixel-sdk on the
emulator's pty under :class:`companion.servo.worker.BusWorker`, a pymavlink script on the
scripts endpoint, the sim's truth for where the body went."""

from __future__ import annotations

import time

import pytest

from foundation import protocol as P
from foundation.params import load_robot
from foundation.protocol import MavResult
from tests.e2e.vehicle_harness import Vehicle, report

pytestmark = pytest.mark.timeout(240)


def test_with_the_bus_on_an_io_thread_the_robot_walks_and_a_latched_servo_is_rebooted(tmp_path):
    robot = load_robot()
    grip = robot.servo(robot.leg_names[0], "gripper").id
    with Vehicle(tmp_path, truth=True, companion_args=("--servo-io", "thread")) as v:
        link = v.link
        # a walk: goals, split reads and health reads all go through the I/O thread
        t_walk = link.walk(0.42)
        _, result = link.wait_ack(P.CMD_WALK, t_walk, 90.0)
        assert result == MavResult.ACCEPTED
        t_done = time.monotonic()
        walked = v.truth.moved_m(t_walk, t_done)
        assert walked > 0.3, walked
        # a latched hardware error, then a reboot over MAVLink: blocking calls queued behind
        # the tick's transactions, their answers back in the tick
        link.set_param("SIM_SRV_HWERR", 4)
        t0, _ = link.set_param("SIM_SRV_HWERR_ID", grip)
        link.wait_text(rf"servo fault: .*servo {grip}\b.*overheating", t0, 20.0)
        link.set_param("SIM_SRV_HWERR_ID", 0)
        link.wait_text(r"^safe stance reached$", t0, 20.0)
        t = link.command(P.CMD_SERVO_REBOOT, grip)
        _, result = link.wait_ack(P.CMD_SERVO_REBOOT, t, 15.0)
        assert result == MavResult.ACCEPTED
        link.wait_text(r"servo fault cleared", t, 15.0)
        report("servo bus on an I/O thread", walked_m=round(walked, 3), walk_s=round(t_done - t_walk, 1))
    assert "servo bus on an I/O thread" in v.companion_log()
