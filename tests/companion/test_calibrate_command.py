"""CALIBRATE (61005; 31015 before the dialect): decoding, the supervisor's guards and aborts, the component's external-pose
refusal, the body's routine and the onboard calibrator's failures (nothing written).

The whole path on real processes is tests/e2e/test_calibrate_robot.py.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from companion.calibration import ROUTINE_POSES, RoutinePlan, RoutineTiming
from companion.component import CompanionComponent
from companion.ground_nav import GroundNav
from companion.onboard_calibration import OnboardCalibration
from companion.supervisor import (
    Ack,
    CommandReceived,
    FcTelemetry,
    FcUpdate,
    FlightCommand,
    ForwardToFc,
    GripperRequest,
    HaltAndStand,
    LimbMoveRequest,
    LinkChanged,
    MotionDone,
    MoveToPose,
    Pose,
    RotorAssistRequest,
    ServoFault,
    StartCalibration,
    StopAndStandRequest,
    StopGait,
    Supervisor,
    SupervisorStatus,
    TurnRequest,
    step,
)
from foundation import protocol as P
from foundation.protocol import (
    CalibrateRequest,
    MavResult,
    ProtocolError,
    decode_command,
    encode_request,
)
from foundation.protocol import SupervisorState as S
from tests.companion.test_body import Recorder, rig, ticks_until  # noqa: F401  (the body rig)
from tests.companion.test_supervisor import ARM, ARMED, GROUND, WALK, acks, denied, on_ground, run

CAL = CalibrateRequest(save=True)
AIR = FcTelemetry(armed=True, custom_mode=4, landed_state=2, battery_remaining_pct=90, yaw_rad=0.0)


# ---- protocol ---------------------------------------------------------------------------------


def test_decode_defaults_and_roundtrip():
    assert decode_command(P.CMD_CALIBRATE, (0, 0, 0, 0, 0, 0, 0)) == CalibrateRequest(False, 0.8, 1.2, 0.5)
    nan = math.nan
    assert decode_command(P.CMD_CALIBRATE, (1, nan, nan, nan, 0, 0, 12)) == CalibrateRequest(True)
    req = CalibrateRequest(True, 0.4, 0.6, 0.3)
    assert decode_command(*encode_request(req)) == req
    assert P.CMD_CALIBRATE in P.LONG_RUNNING


@pytest.mark.parametrize("params, fragment", [
    ((2, 0, 0, 0, 0, 0, 0), "save (param1)"),
    ((1, 0.1, 0, 0, 0, 0, 0), "hold time"),
    ((1, 0, 60, 0, 0, 0, 0), "move time"),
    ((1, 0, 0, math.inf, 0, 0, 0), "max sigma"),
    ((1, 0, 0, 0, 0, 0, 1.5), "request id"),
])
def test_bad_calibrate_params_are_denied(params, fragment):
    with pytest.raises(ProtocolError) as exc:
        decode_command(P.CMD_CALIBRATE, params)
    assert exc.value.result == MavResult.DENIED and fragment in exc.value.reason


# ---- supervisor -------------------------------------------------------------------------------


def calibrating():
    s, acts = run(on_ground(), CommandReceived(1, CAL))
    assert s.state == S.CALIBRATING
    return s, acts


def test_calibrate_starts_and_ends_accepted_standing():
    s, acts = calibrating()
    assert acks(acts, 1) == [Ack(1, MavResult.IN_PROGRESS)]
    assert StartCalibration(1, CAL) in acts
    s, acts = run(s, MotionDone(1, True, "saved"))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)]
    assert s.state == S.ON_GROUND and s.legs_pose == Pose.STANCE and s.motion is None


def test_an_untrusted_fit_ends_failed_with_its_reason():
    s, _ = calibrating()
    s, acts = run(s, MotionDone(1, False, "leg right_front hip yaw not determined (nothing written)"))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and "not determined" in a.reason
    assert s.state == S.ON_GROUND and s.legs_pose == Pose.STANCE


def _walking():
    s, _ = run(on_ground(), CommandReceived(9, WALK))
    return s


def _grasping():
    s, _ = run(on_ground(), CommandReceived(9, LimbMoveRequest(0, (0.3, 0.3, 0.3))))
    return s


def _gripper_closed():
    s, _ = run(on_ground(), CommandReceived(9, GripperRequest(0, True)))
    return s


def _servo_fault():
    s, _ = run(on_ground(), ServoFault("servo 3 silent"), MotionDone(-1))
    return s


@pytest.mark.parametrize("make, fragment", [
    (lambda: SupervisorStatus(), "no FC telemetry"),
    (lambda: run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR))[0], "in the air"),
    (_walking, "walking"),
    (_grasping, "manipulation"),
    (_gripper_closed, "gripper [1] closed"),
    (_servo_fault, "servo fault"),
    (lambda: run(on_ground(), FcUpdate(ARMED))[0], "motors armed"),
    (lambda: run(SupervisorStatus(), FcUpdate(FcTelemetry(armed=False, landed_state=0)))[0], "does not say landed"),
    (lambda: run(on_ground(), LinkChanged("fc", False))[0], "FC link lost"),
    (lambda: calibrating()[0], "already calibrating"),
])
def test_calibrate_is_refused_unless_standing_idle_on_the_ground(make, fragment):
    s = make()
    s2, acts = run(s, CommandReceived(5, CAL))
    assert fragment in denied(acts, 5)
    assert not any(isinstance(a, StartCalibration) for a in acts)
    assert s2.state == s.state


def test_calibrate_is_refused_without_a_fresh_external_pose():
    _, acts = run(on_ground(), CommandReceived(5, CalibrateRequest(pose_problem="no fresh external pose")))
    assert "no fresh external pose" in denied(acts, 5)


@pytest.mark.parametrize("req, fragment", [
    (WALK, "calibrating"), (TurnRequest(1.0), "calibrating"), (LimbMoveRequest(0, (0.3, 0.3, 0.3)), "calibrating"),
    (GripperRequest(1, True), "calibrating"), (RotorAssistRequest(0.3, True), "calibrating"),
])
def test_nothing_else_moves_the_legs_while_calibrating(req, fragment):
    s, _ = calibrating()
    s2, acts = run(s, CommandReceived(6, req))
    assert fragment in denied(acts, 6) and s2.state == S.CALIBRATING


def test_arming_is_refused_while_calibrating():
    s, _ = calibrating()
    d = step(s, FlightCommand(6, 400, ARM))
    assert d.denied is not None and "calibrating" in d.denied.reason
    assert not any(isinstance(a, ForwardToFc) for a in d.actions)


def test_stop_and_stand_aborts_the_calibration_failed_and_stands():
    s, _ = calibrating()
    s, acts = run(s, CommandReceived(2, StopAndStandRequest()))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and "STOP_AND_STAND" in a.reason and "nothing written" in a.reason
    assert StopGait(2) in acts and s.state == S.ON_GROUND
    s, acts = run(s, MotionDone(1, False, "stopped"), MotionDone(2))   # the routine's own end: ignored
    assert acks(acts, 1) == [] and acks(acts, 2) == [Ack(2, MavResult.ACCEPTED)]
    assert s.legs_pose == Pose.STANCE


@pytest.mark.parametrize("event, fragment, action", [
    (ServoFault("servo 7 overheating"), "servo fault", HaltAndStand),
    (LinkChanged("fc", False), "FC link lost", StopGait),
])
def test_a_fault_aborts_the_calibration(event, fragment, action):
    s, _ = calibrating()
    s, acts = run(s, event)
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and fragment in a.reason
    assert any(isinstance(x, action) for x in acts) and s.state == S.ON_GROUND


def test_low_battery_refuses_and_aborts_the_calibration():
    low = FcTelemetry(armed=False, landed_state=1, battery_remaining_pct=10, yaw_rad=0.0)
    s, _ = run(on_ground(), FcUpdate(low))
    _, acts = run(s, CommandReceived(5, CAL))
    assert "battery low" in denied(acts, 5) and not any(isinstance(a, StartCalibration) for a in acts)
    s, _ = calibrating()
    s, acts = run(s, FcUpdate(low))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and "battery low" in a.reason and "nothing written" in a.reason
    assert any(isinstance(x, StopGait) for x in acts) and s.state == S.ON_GROUND and s.legs_pose == Pose.MOVING


def test_lift_off_aborts_the_calibration():
    s, _ = calibrating()
    s, acts = run(s, FcUpdate(AIR))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and s.state == S.IN_FLIGHT


# ---- component + ground nav: the external-pose check ------------------------------------------


class _Sent(list):
    def __call__(self, msg):
        self.append(msg)


def test_ground_nav_says_why_its_external_pose_would_not_do(robot):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from foundation.estimator_params import load_estimator
    from modes.walk.kinematics import LegKinematics

    estimator_params = load_estimator()

    now = [100.0]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    nav = GroundNav(estimator_params, LegKinematics.from_params(robot), _Sent(), mav, clock=lambda: now[0])
    assert "no ground-pose estimate" in nav.external_pose_problem()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for m in (fc.local_position_ned_encode(0, 0.0, 0.0, 0.0, 0, 0, 0), fc.attitude_encode(0, 0, 0, 0.1, 0, 0, 0),
              fc.extended_sys_state_encode(0, 1)):
        nav.on_fc_message(mavlink.MAVLink(None).decode(bytearray(m.pack(fc))))
    assert "no external pose" in nav.external_pose_problem()
    ext = mavlink.MAVLink(None, srcSystem=245, srcComponent=197)
    nav.on_external_pose(mavlink.MAVLink(None).decode(bytearray(
        ext.att_pos_mocap_encode(0, [1, 0, 0, 0], 0.0, 0.0, 0.0).pack(ext))), "gcs")
    assert nav.external_pose_problem() is None
    now[0] += 1.5
    assert "1.5 s old" in nav.external_pose_problem()


def test_component_denies_calibrate_with_the_pose_reason_as_statustext():
    comp = CompanionComponent(Supervisor(), None)
    comp.statustext = lambda text, severity=6: texts.append(text)
    texts: list[str] = []
    comp.supervisor.handle(FcUpdate(GROUND))
    comp.calibration_pose_check = lambda: "no fresh external pose (the last one is 3.0 s old, > 1 s)"
    sent = []
    comp._send_ack = lambda p, result, progress: sent.append((p.command, result))
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    msg = mavlink.MAVLink(None).decode(bytearray(gcs.command_long_encode(1, 191, P.CMD_CALIBRATE, 0, 1, 0, 0, 0, 0, 0,
                                                                         7).pack(gcs)))
    comp._companion_command(msg, "scripts")
    assert sent == [(P.CMD_CALIBRATE, MavResult.DENIED)]
    assert any(t.startswith("CALIBRATE DENIED: calibration refused: no fresh external pose") for t in texts)


# ---- body: the routine on the emulated servos --------------------------------------------------


def _short_plan(body, poses=ROUTINE_POSES[:3]):
    return RoutinePlan(body.engine.kin, body.engine.standing_feet(),
                       RoutineTiming(settle_s=0.3, move_s=0.4, hold_s=0.3, average_s=0.2), poses=poses)


def test_body_plays_the_routine_and_ends_standing(rig):  # noqa: F811
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    done = []
    plan = _short_plan(body)
    body.start()
    try:
        body.play_routine(11, plan, lambda *a: done.append(a))
        ticks_until(body, lambda: body.routine_clock is not None, 200)
        time.sleep(plan.hold_window(1)[1] - 0.1)          # in the first excursion's hold
        fb = body.feedback                    # the loop's own reading (it owns the port)
        assert np.max(np.abs(fb.legs_rad - plan.q[1])) < math.radians(1.0)
        assert np.max(np.abs(fb.legs_rad - plan.q[0])) > math.radians(1.0)   # it did move
        ticks_until(body, lambda: done, 1000)
    finally:
        body.stop_loop()
    assert done == [(11, True, "")] and body.routine_clock is None and body.engine.state == "standing"
    assert rec.done == []                    # the routine reports to its caller, not the component


def _routine_under_way(body) -> list:
    """Stand, start the loop and the short routine (request 11), and let it move to the first
    excursion; returns the list its end is reported to. The caller stops the loop."""
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    done = []
    body.start()
    body.play_routine(11, _short_plan(body), lambda *a: done.append(a))
    time.sleep(0.6)
    return done


@pytest.mark.parametrize("action, why", [(StopGait(12), "stopped"), (MoveToPose(12, Pose.STANCE), "sent to stance")],
                         ids=["stop", "stand (lift-off)"])
def test_a_stop_mid_routine_aborts_it_and_returns_to_stance(rig, action, why):  # noqa: F811
    emu, bus, body, rec = rig
    done = _routine_under_way(body)
    try:
        body.execute(action)
        ticks_until(body, lambda: (12, True, "") in rec.done, 1000)
    finally:
        body.stop_loop()
    assert done == [(11, False, why)] and body.engine.state == "standing" and body.routine_clock is None


# ---- onboard calibration: failures write nothing ----------------------------------------------


class _FakeBody:
    def __init__(self, kin, feet):
        self.engine = type("E", (), {"kin": kin, "standing_feet": lambda self: feet})()
        self.played = []
        self.routine_clock = None
        self.feedback = None

    def play_routine(self, token, plan, on_done):
        self.played.append((token, plan, on_done))


class _FakeComponent:
    def __init__(self):
        self.done, self.texts = [], []

    def motion_done(self, token, ok=True, reason=""):
        self.done.append((token, ok, reason))

    def statustext(self, text, severity=6):
        self.texts.append(text)


def test_an_untrusted_fit_writes_nothing_and_fails_with_its_reason(robot, gait_params, tmp_path):
    from modes.walk.engine import GaitEngine

    engine = GaitEngine(robot, gait_params)
    body, comp = _FakeBody(engine.kin, engine.standing_feet()), _FakeComponent()
    (tmp_path / "calibration.toml").write_text("untouched")
    cal = OnboardCalibration(body, None, comp, lambda fn: fn(), params_dir=tmp_path, applied=None,
                             leg_names=robot.leg_names)
    cal.start(StartCalibration(3, CalibrateRequest(save=True)))
    token, plan, on_done = body.played[0]
    assert token == 3 and len(plan.q) == len(ROUTINE_POSES)
    on_done(3, True, "")                     # the routine ended, but no hold was averaged
    # too few holds is the data's fault: marked so (calibrate --robot --retries repeats it)
    assert comp.done == [(3, False, "0 held poses; the fit needs at least 6 (nothing written) "
                                    + P.CALIBRATION_RETRYABLE)]
    assert (tmp_path / "calibration.toml").read_text() == "untouched"
    assert list(tmp_path.glob("calibration.toml.bak-*")) == []
    cal.start(StartCalibration(4, CalibrateRequest(save=True)))   # a new one may start
    body.played[-1][2](4, False, "halted")
    assert comp.done[-1] == (4, False, "halted")


def test_the_external_pose_going_away_mid_routine_aborts_it(robot, gait_params, tmp_path):
    from modes.walk.engine import GaitEngine

    engine = GaitEngine(robot, gait_params)
    body, comp = _FakeBody(engine.kin, engine.standing_feet()), _FakeComponent()
    aborted = []
    body.abort_routine = lambda token, reason: aborted.append((token, reason))
    nav = type("N", (), {"problem": None, "estimator": None,
                         "external_pose_problem": lambda self, age: self.problem})()
    cal = OnboardCalibration(body, nav, comp, lambda fn: fn(), params_dir=tmp_path, applied=None,
                             leg_names=robot.leg_names, clock=lambda: 10.0)
    cal.start(StartCalibration(5, CalibrateRequest(save=True)))
    body.routine_clock = (5, 9.0)
    cal.sample()                                  # fresh pose, between windows: nothing
    assert aborted == []
    nav.problem = "no fresh external pose (the last one is 1.2 s old, > 1 s)"
    cal.sample()
    cal.sample()                                  # once
    assert aborted == [(5, "aborted, nothing written: no fresh external pose (the last one is 1.2 s old, > 1 s)")]
    body.played[0][2](5, False, aborted[0][1])    # the body stands again and reports
    assert comp.done == [(5, False, aborted[0][1])]
    assert not (tmp_path / "calibration.toml").exists()


def test_body_abort_returns_to_stance_then_reports(rig):  # noqa: F811
    emu, bus, body, rec = rig
    done = _routine_under_way(body)
    try:
        body.abort_routine(11, "external pose lost")
        ticks_until(body, lambda: done, 1000)
    finally:
        body.stop_loop()
    assert done == [(11, False, "external pose lost")] and body.engine.state == "standing"
    assert rec.done == []


def test_only_samples_with_the_legs_still_are_averaged(robot, gait_params, tmp_path):
    from companion.servo.interfaces import JointFeedback
    from modes.walk.engine import GaitEngine

    engine = GaitEngine(robot, gait_params)
    body, comp = _FakeBody(engine.kin, engine.standing_feet()), _FakeComponent()
    now = [0.0]
    est = type("Est", (), {"predict_to": lambda self, t: None,
                           "estimate": type("E", (), {"north_m": 0.0, "east_m": 0.0, "yaw_rad": 0.0})()})()
    nav = type("N", (), {"estimator": est, "roll_rad": 0.0, "pitch_rad": 0.0, "process": lambda self: None,
                         "external_pose_problem": lambda self, age: None})()
    cal = OnboardCalibration(body, nav, comp, lambda fn: fn(), params_dir=tmp_path, applied=None,
                             leg_names=robot.leg_names, clock=lambda: now[0])
    cal.start(StartCalibration(5, CalibrateRequest()))
    body.routine_clock = (5, 0.0)
    q = engine.standing_joints()
    a, b = cal.run.holds.windows[0]            # the first hold: standing, 0.2..0.5 s
    for k in range(int(b / 0.02) + 1):         # still: every sample in the window is taken
        now[0] = k * 0.02
        body.feedback = JointFeedback(now[0], q, np.zeros(4))
        cal.sample()
    still = cal.run.holds.counts()[0]
    assert still >= 14 and cal.run.unsettled == 0
    a, b = cal.run.holds.windows[1]
    for k in range(int((a - 0.3) / 0.02), int(b / 0.02) + 1):    # moving at 0.1 rad/s through hold 1
        now[0] = k * 0.02
        body.feedback = JointFeedback(now[0], q + 0.1 * now[0], np.zeros(4))
        cal.sample()
    assert cal.run.holds.counts()[1] == 0 and cal.run.unsettled >= 14
