"""Companion component tests on real loopback sockets.

Rig: a fake FC (TCP server sending 1/1 heartbeats and EXTENDED_SYS_STATE), the router with the
companion component attached, and a pymavlink "script" peer on UDP. The tests check the frames
that come back: acks (result, progress, source id), STATUSTEXT reasons, heartbeats, what the FC
receives, and what the executor was asked to do.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.component import CompanionComponent
from companion.leg_loop.joint_log import JointCsvLogger
from companion.router import Router
from companion.supervisor import (
    GripperChanged,
    HaltAndStand,
    SetGripper,
    StartGait,
    StopGait,
    Supervisor,
    SupervisorConfig,
)
from companion.tlog import TlogWriter, read_tlog
from foundation import protocol as P
from foundation.protocol import GripperState, MavResult
from tests.companion.fake_fc import FakeFc, parse_all
from tests.mavproxy_exe import MAVPROXY, needs_mavproxy

pytestmark = pytest.mark.timeout(60)




class Script:
    """A pymavlink peer on UDP as 245/190, the router's udpout endpoint talks to it."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.router_addr = None
        self.inbox: list = []
        self.chunks: dict[int, list] = {}
        self.chunked_ids: set[int] = set()

    def pump(self, wait_s=0.1):
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.router_addr = addr
            for m in parse_all(self.parser, data):
                if m.get_type() == "STATUSTEXT" and m.id != 0:   # reassemble chunked text
                    self.chunked_ids.add(m.id)
                    parts = self.chunks.setdefault(m.id, [])
                    parts.append(m.text)
                    if len(m.text) < 50:
                        m.text = "".join(self.chunks.pop(m.id))
                        self.inbox.append(m)
                    continue
                self.inbox.append(m)

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.router_addr)

    def command(self, cmd, *params, target=(1, 191)):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], cmd, 0, *p))

    def wait_for(self, pred, timeout_s=3.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for i, m in enumerate(self.inbox):
                if pred(m):
                    del self.inbox[i]
                    return m
            self.pump(0.05)
        raise AssertionError("expected message did not arrive")

    def ack(self, cmd, result=None, src=(1, 191), timeout_s=3.0):
        return self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                             and (result is None or m.result == result)
                             and (m.get_srcSystem(), m.get_srcComponent()) == src, timeout_s)

    def text(self, fragment, timeout_s=3.0):
        return self.wait_for(lambda m: m.get_type() == "STATUSTEXT" and fragment in m.text, timeout_s)

    def close(self):
        self.sock.close()


class RecordingExecutor:
    def __init__(self):
        self.actions = []
        self.fail_with: Exception | None = None

    def execute(self, action):
        if self.fail_with is not None:
            raise self.fail_with
        self.actions.append(action)

    def of(self, kind):
        return [a for a in self.actions if isinstance(a, kind)]


@pytest.fixture
def rig(tmp_path):
    fc, script = FakeFc(), Script()
    executor = RecordingExecutor()
    router = Router()
    tlog = TlogWriter(tmp_path / "session.tlog", flush_every=1)
    comp = CompanionComponent(Supervisor(SupervisorConfig()), executor, fc_timeout_s=0.5,
                              named_values_rate_hz=10)
    try:
        fc.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        router.add_endpoint("script", f"udpout:127.0.0.1:{script.port}")
        router.frame_hooks.append(tlog.write)
        comp.attach(router)
        router.start()
        script.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191)
        script.send(script.mav.heartbeat_encode(6, 8, 0, 0, 4))
        script.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        yield fc, script, comp, executor, router, tmp_path
    finally:
        router.stop()
        fc.close()
        script.close()
        tlog.close()


def wait_until(pred, timeout_s=3.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_heartbeat_carries_the_supervisor_state(rig):
    fc, script, comp, *_ = rig
    hb = script.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191)
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.base_mode == 0 and hb.custom_mode == 0       # the autopilot's fields: left alone
    assert hb.system_status == mavlink.MAV_STATE_STANDBY    # idle on the ground
    nv = script.wait_for(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == P.NV_STATE)
    assert nv.value == P.SupervisorState.ON_GROUND


def test_walk_acks_in_progress_then_accepted_and_retries_are_harmless(rig):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, 1.0, 90.0, 1, 0, 0)
    ack = script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert (ack.target_system, ack.target_component) == (245, 190)
    script.text("state WALKING")
    script.command(P.CMD_WALK, 1.0, 90.0, 1, 0, 0)          # MAVSDK-style retry
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert wait_until(lambda: len(executor.of(StartGait)) == 1)
    time.sleep(0.2)
    (gait,) = executor.of(StartGait)
    assert gait.gait == "canter" and gait.direction_rad == pytest.approx(1.5708, abs=1e-4)
    comp.progress(gait.token, 0.5)
    script.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.result == MavResult.IN_PROGRESS
                    and m.progress == 50)                   # in the keep-alive
    comp.motion_done(gait.token)
    final = script.ack(P.CMD_WALK, MavResult.ACCEPTED)
    assert final.progress == 100
    script.command(P.CMD_WALK, 1.0, 90.0, 1, 0, 0)          # a late retry: re-acked, not rerun
    script.ack(P.CMD_WALK, MavResult.ACCEPTED)
    time.sleep(0.1)
    assert len(executor.of(StartGait)) == 1


def test_a_retry_after_a_lost_final_ack_of_a_long_walk_is_re_acked_not_walked_again(rig):
    """Found by the lossy-link drill (tests/e2e/test_fault_drills_links.py): a walk outlasts the
    1.6 s retry window counted from its arrival; when its final ACCEPTED is lost, MAVSDK resends
    the same WALK some 1.5-2.5 s later, and the companion took that for a new walk."""
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert wait_until(lambda: len(executor.of(StartGait)) == 1)
    time.sleep(P.DUPLICATE_WINDOW_S + 0.3)          # a walk longer than the arrival window
    comp.motion_done(executor.of(StartGait)[0].token)
    script.ack(P.CMD_WALK, MavResult.ACCEPTED)      # (pretend this one was lost on the way)
    time.sleep(1.5)
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0)   # MAVSDK's retry
    script.ack(P.CMD_WALK, MavResult.ACCEPTED)
    assert "ended ACCEPTED" in script.text("not run again").text
    time.sleep(0.2)
    assert len(executor.of(StartGait)) == 1
    # another companion command in between: the same walk again is a new walk
    script.command(P.CMD_STOP_AND_STAND, 0)
    script.ack(P.CMD_STOP_AND_STAND, MavResult.ACCEPTED)
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert wait_until(lambda: len(executor.of(StartGait)) == 2)


def test_a_request_id_makes_a_late_retry_a_retry_and_a_new_id_a_new_walk(rig, monkeypatch):
    """MAVSDK 4's mavlink_direct waits ~10 s for a final ack it missed before giving up (seen
    in the lossy-link drill), longer than any timing window; a request id in param7 tells a
    retry from a new command whatever the timing. (Windows shortened here to keep it quick.)"""
    fc, script, comp, executor, *_ = rig
    monkeypatch.setattr(P, "DUPLICATE_WINDOW_S", 0.2)
    monkeypatch.setattr(P, "DUPLICATE_AFTER_FINAL_S", 0.3)
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0, 0, 77)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert wait_until(lambda: len(executor.of(StartGait)) == 1)
    time.sleep(0.3)
    comp.motion_done(executor.of(StartGait)[0].token)
    script.ack(P.CMD_WALK, MavResult.ACCEPTED)
    time.sleep(0.8)                                  # past both timing windows
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0, 0, 77)     # the same request: a retry
    script.ack(P.CMD_WALK, MavResult.ACCEPTED)
    assert "same request id" in script.text("not run again").text
    time.sleep(0.2)
    assert len(executor.of(StartGait)) == 1
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0, 0, 78)     # a new request: a new walk
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    assert wait_until(lambda: len(executor.of(StartGait)) == 2)


@pytest.mark.parametrize("bad", [1.5, -3.0, float(2 ** 24), float("inf")])
def test_a_malformed_request_id_is_denied(rig, bad):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, 0.3, 0.0, 0, 0, 0, 0, bad)
    script.ack(P.CMD_WALK, MavResult.DENIED)
    assert "request id" in script.text("WALK DENIED").text
    assert executor.actions == []


def test_bad_parameters_are_denied_with_a_reason(rig):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, -1.0, 0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.DENIED)
    assert "distance" in script.text("WALK DENIED").text
    script.command(31019)
    script.ack(31019, MavResult.UNSUPPORTED)
    script.text("31019 UNSUPPORTED")
    script.command(512, 397)                    # a GCS probing for component metadata
    script.ack(512, MavResult.UNSUPPORTED)
    script.pump(0.3)
    assert not [m for m in script.inbox if m.get_type() == "STATUSTEXT" and "512" in m.text]
    assert executor.actions == []


def test_walk_in_the_air_is_denied(rig):
    fc, script, comp, executor, *_ = rig
    fc.armed, fc.landed_state = True, 2
    script.text("state IN_FLIGHT")
    script.command(P.CMD_WALK, 1.0, 0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.DENIED)
    assert "in the air" in script.text("WALK DENIED").text
    assert executor.of(StartGait) == []


def test_gripper_command_for_component_zero_is_answered_by_the_companion(rig):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_DO_GRIPPER, 2, 1, target=(1, 0))
    assert wait_until(lambda: executor.of(SetGripper) == [SetGripper(1, True)])
    # the grab ends on what the gripper's servo shows (the leg loop's judgement)
    comp.leg_event(GripperChanged(1, GripperState.HOLDING, "holding: stopped 12.0 deg short of closed"))
    script.ack(P.CMD_DO_GRIPPER, MavResult.ACCEPTED)
    assert "12.0 deg short" in script.text("gripper 2: holding").text
    time.sleep(0.2)
    assert all(c.command != P.CMD_DO_GRIPPER for c in fc.commands())


def test_arm_while_walking_is_denied_on_the_fcs_behalf(rig):
    fc, script, comp, executor, *_ = rig
    script.command(400, 1, target=(1, 1))            # idle: goes to the FC unchanged
    assert wait_until(lambda: any(c.command == 400 for c in fc.commands()))
    script.command(P.CMD_WALK, 1.0, 0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    script.command(400, 1, 0, 0, 0, 0, 0, 1.0, target=(1, 1))
    ack = script.ack(400, MavResult.DENIED, src=(1, 1))
    assert (ack.target_system, ack.target_component) == (245, 190)
    assert "gait" in script.text("DENIED").text
    time.sleep(0.2)
    assert sum(c.command == 400 for c in fc.commands()) == 1


def test_fc_link_loss_stops_the_gait_and_fails_the_walk(rig):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, 2.0, 0, 2, 0, 0)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    fc.beating = False
    script.text("FC link lost", timeout_s=3)
    assert wait_until(lambda: executor.of(StopGait))
    script.ack(P.CMD_WALK, MavResult.FAILED)
    hb = script.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL


def test_servo_fault_halts_and_reports(rig):
    fc, script, comp, executor, *_ = rig
    script.command(P.CMD_WALK, 1.0, 0, 0, 0, 0)
    script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
    comp.servo_fault("servo 6 overload")
    script.text("servo 6 overload")
    assert wait_until(lambda: executor.of(HaltAndStand))
    assert "servo fault" in script.text("WALK FAILED").text


def test_low_battery_refuses_arming_with_the_reason(rig):
    fc, script, comp, executor, *_ = rig
    fc.battery_pct = 15
    script.text("battery low (15%)")
    script.command(400, 1, target=(1, 1))
    script.ack(400, MavResult.DENIED, src=(1, 1))
    assert "battery low (15%)" in script.text("ARM DENIED").text
    time.sleep(0.2)
    assert all(c.command != 400 for c in fc.commands())


def test_script_link_loss_is_reported_and_its_return_too(rig):
    fc, script, comp, executor, *_ = rig
    comp.gcs.timeout_s = 0.4                    # default 5 s (FS_GCS_TIMEOUT)
    script.text("GCS link lost: continuing")
    assert comp.supervisor.status.faults & P.Faults.GCS_LINK_LOST
    script.send(script.mav.heartbeat_encode(6, 8, 0, 0, 4))
    script.text("gcs link back")
    nv = script.wait_for(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == P.NV_FAULTS
                         and m.value == 0)
    assert nv.value == 0


def test_executor_refusal_fails_the_command_with_its_reason(rig):
    fc, script, comp, executor, *_ = rig
    executor.fail_with = ValueError("leg right_front knee needs 9.1 rad/s, servo allows 5.3")
    script.command(P.CMD_WALK, 1.0, 0, 2, 2.0, 0)
    script.ack(P.CMD_WALK, MavResult.FAILED)
    assert "knee" in script.text("WALK FAILED").text


def test_long_statustext_is_sent_in_chunks(rig):
    fc, script, comp, executor, router, _ = rig
    text = "x" * 60 + " end of a long reason"
    router.call_soon(lambda: comp.statustext(text, 4))
    got = script.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.text.endswith("long reason"))
    assert got.text == text and got.id in script.chunked_ids and got.chunk_seq == 1


def test_session_tlog_reads_back_with_pymavlink(rig):
    fc, script, comp, executor, router, tmp_path = rig
    script.pump(0.3)
    ours = list(read_tlog(tmp_path / "session.tlog"))
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for _, m in ours)
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 for _, m in ours)
    stamps = [t for t, _ in ours]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60
    mlog = mavutil.mavlink_connection(str(tmp_path / "session.tlog"))
    n = 0
    while mlog.recv_match(type="HEARTBEAT") is not None:
        n += 1
    mlog.close()
    assert n >= 2


def test_joint_csv_logger(tmp_path):
    path = tmp_path / "joints.csv"
    with JointCsvLogger(path, ("rf", "rh", "lh", "lf")) as log:
        log.row(0.005, "WALKING", [[0.1, -0.4, -1.1]] * 4, [0.0] * 4, (1.0, 2.0, -0.3), 0.2)
        with pytest.raises(ValueError):
            log.row(0.01, "WALKING", [[0.1, 0.2]] * 4, [0.0] * 4)
        log.row(0.01, "WALKING", [[0.1, -0.4, -1.1]] * 4, [0.0] * 4, goals_rad=[[0.2, -0.5, -1.2]] * 4)
        with pytest.raises(ValueError):
            log.row(0.015, "WALKING", [[0.1, -0.4, -1.1]] * 4, [0.0] * 4, goals_rad=[[0.2, -0.5]] * 4)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("time_s,state,rf_hip_yaw_rad")
    assert len(lines) == 3 and lines[1].split(",")[3] == "-0.400000"
    header = lines[0].split(",")
    assert header[-12] == "rf_hip_yaw_goal_rad" and header[-1] == "lf_knee_goal_rad"
    first, second = lines[1].split(","), lines[2].split(",")
    assert first[-12:] == [""] * 12                         # no goals given: empty, not made up
    assert second[header.index("rf_hip_pitch_goal_rad")] == "-0.500000"


@needs_mavproxy
def test_mavproxy_sees_the_vehicle_through_the_companion_and_gets_its_refusals(tmp_path):
    """MAVProxy (the real ground station, a subprocess) on the companion's GCS endpoint, the
    FC stub behind it: MAVProxy detects 1:1 and 1:191, changes mode, is refused arming while a
    script's walk runs, and arms once the walk is done."""
    import subprocess
    import sys

    from foundation.params import load_robot
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.params_store import FcParams
    from mav_sim_stub.fc.runner import SimLoop
    from mav_sim_stub.fc.server import RealTimeServer
    from mav_sim_stub.rigid_body import RigidBodyVehicle

    exe = MAVPROXY
    robot = load_robot()
    veh = RigidBodyVehicle(robot)
    server = RealTimeServer(SimLoop(FlightController(veh, FcParams.load(), robot=robot), veh),
                            ["tcp:127.0.0.1:0"])
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    gcs_port = gcs_sock.getsockname()[1]
    gcs_sock.close()
    script, executor, router = Script(), RecordingExecutor(), Router()
    comp = CompanionComponent(Supervisor(), executor)
    lines: list[str] = []
    proc = None

    def expect(fragment, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(fragment in line for line in lines):
                return
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {fragment!r}:\n{''.join(lines)}")

    def say(cmd):
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    try:
        server.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{server.endpoints[0].port}")
        router.add_endpoint("scripts", f"udpout:127.0.0.1:{script.port}")
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{gcs_port}")
        comp.attach(router)
        router.start()
        proc = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{gcs_port}", "--nowait",
                                 "--source-system=255", "--state-basedir", str(tmp_path)],
                                cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        expect("Detected vehicle 1:1 ")
        expect("Detected vehicle 1:191 ")
        expect("Mode STABILIZE")
        say("mode GUIDED")
        expect("DO_SET_MODE: ACCEPTED")
        script.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        script.command(P.CMD_WALK, 1.0, 0, 0, 0, 0)
        script.ack(P.CMD_WALK, MavResult.IN_PROGRESS)
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: DENIED")
        (gait,) = executor.of(StartGait)
        comp.motion_done(gait.token)
        script.ack(P.CMD_WALK, MavResult.ACCEPTED)
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED")
        expect("ARMED")
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        router.stop()
        server.stop()
        script.close()


def test_grab_release_grab_runs_three_times_but_a_retry_once(rig):
    fc, script, comp, executor, *_ = rig
    for action in (1, 0, 1):
        script.command(P.CMD_DO_GRIPPER, 4, action, target=(1, 0))
        if action:
            assert wait_until(lambda: executor.of(SetGripper)[-1:] == [SetGripper(3, True)])
            comp.leg_event(GripperChanged(3, GripperState.EMPTY, "closed on nothing"))
            script.ack(P.CMD_DO_GRIPPER, MavResult.FAILED)
        else:
            script.ack(P.CMD_DO_GRIPPER, MavResult.ACCEPTED)
    script.command(P.CMD_DO_GRIPPER, 4, 1, target=(1, 0))   # a retry of the last grab
    script.ack(P.CMD_DO_GRIPPER, MavResult.FAILED)           # its result again, no new grab
    time.sleep(0.1)
    assert executor.of(SetGripper) == [SetGripper(3, True), SetGripper(3, False), SetGripper(3, True)]


# ---- the protocol's decoding (pure) ----------------------------------------------------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_requests = st.one_of(
    st.builds(P.WalkRequest, st.floats(0.01, 50.0), st.floats(-6.2, 6.2), st.sampled_from(P.GAITS),
              st.floats(0.05, 2.0), st.sampled_from([P.FRAME_BODY, P.FRAME_LOCAL_NED])),
    st.builds(P.StopAndStandRequest, st.booleans()),
    st.builds(P.TurnRequest, st.floats(0.01, 6.2), st.floats(0.05, 2.0)),
    st.builds(P.RotorAssistRequest, st.floats(0.0, 0.99), st.booleans()),
    st.builds(P.LimbMoveRequest, st.integers(0, 3),
              st.one_of(st.none(), st.tuples(*[st.floats(-1.0, 1.0)] * 3))),
    st.builds(P.GripperRequest, st.integers(0, 3), st.booleans()))


@given(_requests)
def test_every_request_survives_encode_and_decode(req):
    """Through the wire: COMMAND_LONG params are float32."""
    command, params = P.encode_request(req)
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    (msg,) = mavlink.MAVLink(None).parse_buffer(mav.command_long_encode(1, 191, command, 0, *params).pack(mav))
    back = P.decode_command(msg.command, CompanionComponent._params(msg))
    assert type(back) is type(req)
    for field in req.__dataclass_fields__:
        a, b = getattr(req, field), getattr(back, field)
        if isinstance(a, float):
            assert b == pytest.approx(a, rel=1e-5, abs=1e-6)
        elif isinstance(a, tuple):
            assert b == pytest.approx(a, rel=1e-5, abs=1e-6)
        else:
            assert a == b


@pytest.mark.parametrize("command, params, result, fragment", [
    (P.CMD_WALK, (0, 0, 0, 0, 0, 0, 0), MavResult.DENIED, "distance"),
    (P.CMD_WALK, (float("nan"), 0, 0, 0, 0, 0, 0), MavResult.DENIED, "finite"),
    (P.CMD_WALK, (1, 0, 4, 0, 0, 0, 0), MavResult.DENIED, "gait"),
    (P.CMD_WALK, (1, 0, 1.5, 0, 0, 0, 0), MavResult.DENIED, "gait"),
    (P.CMD_WALK, (1, 0, 1, 0, 0, 2, 0), MavResult.DENIED, "canter plan"),
    (P.CMD_WALK, (1, 0, 0, 5, 0, 0, 0), MavResult.DENIED, "speed"),
    (P.CMD_WALK, (1, 0, 0, 0, 2, 0, 0), MavResult.DENIED, "frame"),
    (P.CMD_WALK, (1, 400, 0, 0, 0, 0, 0), MavResult.DENIED, "direction"),
    (P.CMD_STOP_AND_STAND, (0.5, 0, 0, 0, 0, 0, 0), MavResult.DENIED, "0 or 1"),
    (P.CMD_TURN, (0, 0, 0, 0, 0, 0, 0), MavResult.DENIED, "nonzero"),
    (P.CMD_ROTOR_ASSIST, (1.2, 1, 0, 0, 0, 0, 0), MavResult.DENIED, "weight fraction"),
    (P.CMD_LIMB_MOVE, (5, 0, 0, 0, 1, 0, 0), MavResult.DENIED, "1..4"),
    (P.CMD_LIMB_MOVE, (1, 2.0, 0, 0, 1, 0, 0), MavResult.DENIED, "box"),
    (P.CMD_DO_GRIPPER, (1, 2, 0, 0, 0, 0, 0), MavResult.DENIED, "release"),
    (31019, (0,) * 7, MavResult.UNSUPPORTED, "not a companion command"),
])
def test_bad_commands_are_refused_not_clipped(command, params, result, fragment):
    with pytest.raises(P.ProtocolError) as err:
        P.decode_command(command, params)
    assert err.value.result == result and fragment in err.value.reason


def test_nan_means_default_for_optional_params():
    req = P.decode_command(P.CMD_WALK, (1.0, 0.0, 0.0, float("nan"), float("nan"), 0, 0))
    assert req.speed_fraction == 1.0 and req.frame == P.FRAME_BODY
