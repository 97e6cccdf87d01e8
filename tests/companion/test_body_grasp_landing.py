"""The body's gripper judgement and landing gear on the wire: the real Dynamixel driver, the
emulator's servos on a pty (their motion model: a gripper closing on nothing, legs hanging free)."""

import math
import time

import numpy as np
import pytest

from companion.leg_loop.body import Body
from companion.servo.driver import DynamixelBus
from companion.supervisor import GRASP_MISSED, MoveLimb, MoveToPose, Pose, SetGripper
from foundation.grasp_params import load_landing
from foundation.protocol import GripperState as G
from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator


class Recorder:
    """Stands in for the companion component (the leg loop's reporter)."""

    executor = None

    def __init__(self):
        self.done, self.grips, self.texts = [], [], []

    def motion_done(self, token, ok=True, reason=""):
        self.done.append((token, ok, reason))

    def progress(self, token, fraction):
        pass

    def servo_fault(self, reason):
        self.texts.append((2, f"servo fault: {reason}"))

    def servo_fault_cleared(self):
        pass

    def feet_loaded(self, count):
        pass

    def set_gait_status(self, phase, walked_m):
        pass

    def set_joints(self, legs_rad):
        pass

    def gripper_changed(self, leg_index, state, reason):
        self.grips.append((leg_index, state, reason))

    def legs_report(self, text, severity=6):
        self.texts.append((severity, text))


@pytest.fixture
def rig(robot, gait_params):
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False)
    path = emu.start()
    bus = DynamixelBus(robot, path, latency_timer_ms=8.0)
    try:
        bus.open()
        body = Body(robot, gait_params, bus, min_assist_fraction=0.25)
        rec = Recorder()
        body.attach(rec)
        body.startup()
        body.start()
        wait(lambda: body.engine.state == "standing", 15.0)
        yield emu, bus, body, rec
        body.close()
    finally:
        bus.close()
        emu.stop()


def wait(pred, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError("condition not reached")


def test_a_grab_on_nothing_is_judged_empty_from_the_servos_position(rig, robot):
    emu, bus, body, rec = rig
    wait(lambda: any(g[:2] == (3, G.OPEN) for g in rec.grips), 2.0)     # the first read: open
    body.execute(SetGripper(3, True))
    wait(lambda: any(g[1] == G.EMPTY for g in rec.grips), 4.0)
    states = [g[1] for g in rec.grips if g[0] == 3]
    assert states[-2:] == [G.CLOSING, G.EMPTY]
    assert "closed on nothing" in rec.grips[-1][2]
    # judged from the measured angle (the loop's latest read): the servo is at closed
    assert body.feedback.grippers_rad[3] == pytest.approx(robot.gripper.closed_rad, abs=math.radians(2))
    body.execute(SetGripper(3, False))
    wait(lambda: rec.grips[-1][1] == G.OPEN, 1.0)


def test_the_landing_pre_shape_is_its_own_pose_on_the_servos_and_touchdown_stands(rig):
    emu, bus, body, rec = rig
    stance_feet = body.engine.kin.fk(body.engine.standing_joints())
    drop = np.asarray(load_landing().foot_drop_m)
    body.execute(MoveToPose(None, Pose.PRESHAPED))
    wait(lambda: any("legs pre-shaped" in t for _, t in rec.texts), 5.0)
    time.sleep(0.3)
    feet = body.engine.kin.fk(body.feedback.legs_rad)
    # measured: every foot lower than at stance by its landing drop, not the stance
    assert np.allclose(feet[:, 2] - stance_feet[:, 2], drop, atol=0.004)
    assert np.allclose(feet[:, :2], stance_feet[:, :2], atol=0.004)
    # touchdown (the FC says landed) with the legs hanging free: each says it found no ground,
    # and the body stands on the stance again
    body.execute(MoveToPose(21, Pose.STANCE))
    wait(lambda: any(d[0] == 21 for d in rec.done), 8.0)
    texts = [t for _, t in rec.texts]
    assert not [t for t in texts if "servo fault" in t]
    assert sum("found no ground" in t for t in texts) == 4
    assert any(t.startswith("landed: level on flat ground") for t in texts), texts
    time.sleep(0.5)
    assert np.allclose(body.feedback.legs_rad, body.engine.standing_joints(), atol=math.radians(1))


def test_a_limb_grasp_over_nothing_reaches_closes_and_fails_with_the_servos_verdict(rig):
    emu, bus, body, rec = rig
    body.execute(MoveLimb(31, 0, (0.36, 0.36, 0.28), grasp_kg=0.3))
    wait(lambda: any(d[0] == 31 for d in rec.done), 12.0)
    (done,) = [d for d in rec.done if d[0] == 31]
    assert done[1] is False and done[2].startswith(GRASP_MISSED) and "closed on nothing" in done[2]
    states = [g[1] for g in rec.grips if g[0] == 0]
    assert states[-3:] == [G.CLOSING, G.EMPTY, G.OPEN]     # it closed, found nothing, opened again
    assert body.engine.limb_leg == 0          # the leg stays at the target
