"""The component and the dialect, on the real router and loopback sockets: the deprecated command
ids, MORPHOGEAR_STATUS (what it carries from the leg loop's side), the NAMED_VALUE_FLOAT option,
and the broadcasts the component does not decode (``wanted_ids``)."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from companion.component import WANTED_BROADCASTS
from companion.servo.interfaces import JointFeedback, ServoHealth
from companion.supervisor import GripperChanged, SetGripper, StartGait
from foundation import dialect
from foundation import protocol as P
from foundation.params import load_robot
from foundation.protocol import CompanionStatus, GripperState, MavResult
from tests.companion import test_component as base
from tests.companion.test_component import RecordingExecutor, wait_until

rig = base.rig          # the component rig: a fake FC, the router, a pymavlink script on UDP

pytestmark = pytest.mark.timeout(60)


def _dialect_parser(script):
    """Let the rig's script decode the dialect (it speaks plain ardupilotmega otherwise)."""
    script.parser = dialect.module().MAVLink(None)
    script.parser.robust_parsing = True


def _status(script, timeout_s=3.0) -> CompanionStatus:
    m = script.wait_for(lambda m: m.get_type() == "MORPHOGEAR_STATUS", timeout_s)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
    return CompanionStatus.from_fields(m.to_dict())


def test_a_deprecated_id_is_answered_under_it_and_named_once_with_its_replacement(rig):
    fc, script, comp, executor, *_ = rig
    script.command(31010, 0.3, 0.0, 0, 0, 0)
    ack = script.ack(31010, MavResult.IN_PROGRESS)                  # the id it came with
    assert (ack.target_system, ack.target_component) == (245, 190)
    text = script.text("deprecated")
    assert "31010" in text.text and "61000" in text.text and "MAV_CMD_MORPHOGEAR_WALK" in text.text
    assert wait_until(lambda: len(executor.of(StartGait)) == 1)
    comp.motion_done(executor.of(StartGait)[0].token)
    script.ack(31010, MavResult.ACCEPTED)
    script.command(31010, 0.4, 0.0, 0, 0, 0)                       # again: counted, not said again
    script.ack(31010, MavResult.IN_PROGRESS)
    script.command(31011, 0)                                        # another old id: said once too
    script.text("command id 31011 is deprecated, send 61001")
    script.pump(0.5)
    assert not [m for m in script.inbox if m.get_type() == "STATUSTEXT" and "31010 is deprecated" in m.text]
    assert comp.deprecated_uses == {31010: 2, 31011: 1}
    script.command(P.CMD_TURN, 30.0)                                # the new ids: no warning
    script.ack(P.CMD_TURN)
    assert set(comp.deprecated_uses) == {31010, 31011}


class FakeBody(RecordingExecutor):
    """What the component reads of the leg loop's BodyProxy: the engine's latest tick, fresh
    feedback, the servos' latest health, the robot's servo map."""

    def __init__(self):
        super().__init__()
        self.robot = load_robot()
        self.engine = SimpleNamespace(status=SimpleNamespace(
            state="walking", gait="canter", phase=0.375, cycle=2, cycles_total=5,
            contacts=np.array([True, False, False, True])))
        self.feedback = JointFeedback(time_s=0.0, legs_rad=np.arange(12, dtype=float).reshape(4, 3) / 10,
                                      grippers_rad=np.array([0.5, 0.6, 0.7, 0.8]))
        knee = {leg: self.robot.servo(leg, "knee").id for leg in self.robot.leg_names}
        yaw2 = self.robot.servo(self.robot.leg_names[1], "hip_yaw").id
        self.health = {knee[self.robot.leg_names[0]]: ServoHealth(knee[self.robot.leg_names[0]], 12.0, 40.0, -0.3, 0),
                       knee[self.robot.leg_names[2]]: ServoHealth(knee[self.robot.leg_names[2]], 12.0, 40.0, 0.05, 0),
                       yaw2: ServoHealth(yaw2, 12.0, 40.0, 0.123, 0)}


def test_the_status_carries_the_leg_loops_side_and_the_supervisors(rig):
    fc, script, comp, _, *_ = rig
    _dialect_parser(script)
    body = FakeBody()
    comp.executor = body
    comp.ground_pose = lambda: (P.GroundPose(2.0, -1.0, 0.5, 0.03), None)
    comp.calibration_pose_check = lambda: None
    for leg in range(4):              # the leg loop's first judgement of each gripper
        comp.leg_event(GripperChanged(leg, GripperState.OPEN, "open"))
    st = _status(script)
    while st.motion is None:                  # one sent before the fake body was in place
        st = _status(script)
    assert st.state == P.SupervisorState.ON_GROUND and st.faults == P.Faults.NONE
    assert st.motion == "walking" and st.gait == "canter" and st.phase == pytest.approx(0.375)
    assert (st.cycle, st.cycles_total) == (2, 5)
    assert np.allclose(st.joints_rad, body.feedback.legs_rad, atol=1e-6)
    assert np.allclose(st.grippers_rad, [0.5, 0.6, 0.7, 0.8], atol=1e-6)
    assert st.joint_loads[0][2] == pytest.approx(-0.3) and st.joint_loads[1][0] == pytest.approx(0.123)
    assert math.isnan(st.joint_loads[1][2]) and math.isnan(st.joint_loads[3][1])     # not read yet
    assert st.feet_in_contact == (True, False, False, True)
    assert st.feet_loaded == (True, False, False, False)        # 0.05 is under the touchdown share
    assert st.grippers == (GripperState.OPEN,) * 4
    assert st.ground == P.GroundPose(pytest.approx(2.0), pytest.approx(-1.0), pytest.approx(0.5),
                                     pytest.approx(0.03))
    assert st.external_pose_fresh
    # a gripper the leg loop judges holding shows so; stale feedback is NaN, not the last angles
    script.command(P.CMD_DO_GRIPPER, 2, 1)
    assert wait_until(lambda: body.of(SetGripper) == [SetGripper(1, True)])
    comp.leg_event(GripperChanged(1, GripperState.HOLDING, "holding: stopped 12.0 deg short of closed"))
    script.ack(P.CMD_DO_GRIPPER, MavResult.ACCEPTED)
    body.feedback = None
    comp.calibration_pose_check = lambda: "no fresh external pose"
    st = _status(script)
    while st.grippers[1] == GripperState.OPEN or not math.isnan(st.joints_rad[0][0]):
        st = _status(script)
    assert st.grippers == (GripperState.UNKNOWN,) * 4          # no feedback: the servos' state is not known
    assert not st.external_pose_fresh and st.ground is not None
    body.feedback = JointFeedback(0.0, np.zeros((4, 3)), np.zeros(4))
    st = _status(script)
    while st.grippers[0] == GripperState.UNKNOWN:
        st = _status(script)
    assert st.grippers == (GripperState.OPEN, GripperState.HOLDING, GripperState.OPEN, GripperState.OPEN)


def test_named_values_are_an_option_the_status_is_not(rig):
    fc, script, comp, *_ = rig
    _dialect_parser(script)
    comp.set_publication_rates(20.0, 0.0)
    script.pump(0.3)
    script.inbox.clear()
    script.pump(1.2)
    kinds = [m.get_type() for m in script.inbox if m.get_srcComponent() == 191]
    assert "NAMED_VALUE_FLOAT" not in kinds and kinds.count("MORPHOGEAR_STATUS") >= 5
    comp.set_publication_rates(5.0, 4.0)
    nv = script.wait_for(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == P.NV_STATE)
    assert nv.value == P.SupervisorState.ON_GROUND
    for bad in ((0.0, 1.0), (5.0, -1.0), (math.nan, 1.0), (5.0, math.inf)):
        with pytest.raises(ValueError):
            comp.set_publication_rates(*bad)


def test_broadcasts_the_component_does_not_read_are_not_decoded_for_it(rig):
    fc, script, comp, *_ = rig
    assert comp.wanted_ids is WANTED_BROADCASTS
    seen = []
    handle = comp.handle_message
    comp.handle_message = lambda msg, source: (seen.append(msg.get_type()), handle(msg, source))
    script.send(script.mav.gps_raw_int_encode(0, 3, 1, 2, 3, 0, 0, 0, 0, 8))      # nobody here reads it
    script.send(script.mav.param_value_encode(b"GUID_OPTIONS", 8.0, 9, 100, 1))   # rotor assist reads it
    script.send(script.mav.heartbeat_encode(6, 8, 0, 0, 4))                       # the GCS link
    assert wait_until(lambda: "HEARTBEAT" in seen and "PARAM_VALUE" in seen)
    time.sleep(0.2)
    assert "GPS_RAW_INT" not in seen
    assert wait_until(lambda: any(m.get_type() == "GPS_RAW_INT" for m in list(fc.received)))  # still forwarded
