"""MorphoGearClient with real MAVSDK against the companion on loopback sockets.

Harness: a fake FC (TCP server, 1/1 heartbeats + EXTENDED_SYS_STATE), the router with the
companion component, and an executor that finishes motions after a while; MAVSDK connects
through the router's UDP endpoint exactly as a mission script does on 14540 (a free port here).
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.gripper import GripperAsync, GripperError

from companion.component import CompanionComponent
from companion.router import Router
from companion.supervisor import (
    GripperChanged,
    MoveLimb,
    SetGripper,
    StartGait,
    StartTurn,
    StopGait,
    Supervisor,
)
from foundation import protocol as P
from foundation.protocol import GripperState, MavResult, SupervisorState
from morphogear.client import CommandCancelled, CommandDenied, CommandFailed, MorphoGearClient
from morphogear.mission import vehicle_ready
from tests.companion.fake_fc import FakeFc

pytestmark = pytest.mark.timeout(90)


class AutoExecutor:
    """Finishes each motion after ``0.3 s + distance`` (progress at half-time); refuses limb
    targets beyond 0.6 m as the grasp mode would."""

    def __init__(self):
        self.comp: CompanionComponent | None = None
        self.actions = []
        self._timers: list[threading.Timer] = []

    def execute(self, action):
        self.actions.append(action)
        if isinstance(action, MoveLimb) and action.target_body_m and max(map(abs, action.target_body_m)) > 0.6:
            raise ValueError("foot target out of reach")
        if isinstance(action, SetGripper) and action.grab:
            # the leg loop's judge after the servo has closed: on nothing here
            t = threading.Timer(0.3, lambda: self.comp.leg_event(
                GripperChanged(action.leg_index, GripperState.EMPTY, "closed on nothing: stopped 0.2 deg from closed")))
            t.daemon = True
            self._timers.append(t)
            t.start()
        token = getattr(action, "token", None)
        if token is None:
            return
        duration = 0.3 + getattr(action, "distance_m", 0.0)
        for delay, fn in ((duration / 2, lambda: self.comp.progress(token, 0.5)),
                          (duration, lambda: self.comp.motion_done(token))):
            t = threading.Timer(delay, fn)
            t.daemon = True
            self._timers.append(t)
            t.start()

    def close(self):
        for t in self._timers:
            t.cancel()


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def vehicle():
    fc, executor, router = FakeFc(ack_commands=True), AutoExecutor(), Router()
    fc.custom_mode = 4                                # GUIDED
    comp = CompanionComponent(Supervisor(), executor, named_values_rate_hz=10)
    executor.comp = comp
    port = free_udp_port()
    try:
        fc.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        router.add_endpoint("script", f"udpout:127.0.0.1:{port}")
        comp.attach(router)
        router.start()
        yield fc, executor, comp, port
    finally:
        executor.close()
        router.stop()
        fc.close()


def run_script(port, body):
    async def main():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(10.0)
            assert system is not None, "no autopilot seen through the router"
            async with MorphoGearClient(system) as mg:
                await mg.wait_for_state(SupervisorState.ON_GROUND, 5.0)
                return await body(system, mg)
    return asyncio.run(asyncio.wait_for(main(), 60))


def test_walk_returns_when_done_and_keeps_mavsdk_waiting_through_progress(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        t0 = time.monotonic()
        await mg.walk(2.0, direction_deg=90, gait="canter")     # 2.3 s: several keep-alives
        return time.monotonic() - t0, list(mg.texts)

    elapsed, texts = run_script(port, body)
    (gait,) = [a for a in executor.actions if isinstance(a, StartGait)]
    assert gait.gait == "canter" and gait.distance_m == 2.0
    assert elapsed >= 2.2                       # returned at the final ack, not the first one
    assert "state WALKING" in texts and "walk done" in texts


def test_each_command_carries_its_own_request_id(vehicle):
    """param7 of the companion's commands: a fresh whole-number id per command (retries keep
    it), so two identical walks in a row are two walks, and a retry is never a third."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    fc, executor, comp, port = vehicle
    walks = []
    parser = mavlink.MAVLink(None)

    def capture(frame):
        for m in parser.parse_buffer(frame) or []:
            if m.get_type() == "COMMAND_LONG" and m.command == P.CMD_WALK:
                walks.append(m.param7)
    comp.router.frame_hooks.append(capture)

    async def body(system, mg):
        await mg.walk(0.1)
        await mg.walk(0.1)
    run_script(port, body)
    assert len([a for a in executor.actions if isinstance(a, StartGait)]) == 2
    ids = sorted(set(walks))
    assert len(ids) == 2 and all(i > 0 and float(i).is_integer() for i in ids), walks


def test_refusals_raise_typed_errors_with_the_reason(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        fc.armed, fc.landed_state = True, 2
        await mg.wait_for_state(SupervisorState.IN_FLIGHT, 5.0)
        with pytest.raises(CommandDenied) as denied:
            await mg.walk(1.0)
        fc.armed, fc.landed_state = False, 1
        await mg.wait_for_state(SupervisorState.ON_GROUND, 5.0)
        with pytest.raises(CommandFailed) as failed:
            await mg.limb_move(1, 0.9, 0.0, 0.3)
        with pytest.raises(ValueError):
            await mg.walk(1.0, gait="moonwalk")
        return denied.value, failed.value

    denied, failed = run_script(port, body)
    assert denied.result == MavResult.DENIED and "in the air" in denied.reason
    assert failed.result == MavResult.FAILED and "out of reach" in failed.reason
    assert not any(isinstance(a, StartGait) for a in executor.actions)


def test_mavsdk_gripper_plugin_drives_the_leg_grippers_and_guards_walking(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        with pytest.raises(GripperError):       # the servo shows it closed on nothing: FAILED
            await GripperAsync(system).grab(3)
        with pytest.raises(CommandDenied) as closed:
            await mg.walk(0.5)
        await mg.gripper(3, grab=False)
        await mg.turn(45.0)
        return closed.value

    closed = run_script(port, body)
    grips = [a for a in executor.actions if isinstance(a, SetGripper)]
    assert grips == [SetGripper(2, True), SetGripper(2, False)]
    assert "closed" in closed.reason
    assert any(isinstance(a, StartTurn) for a in executor.actions)
    assert 211 not in [c.command for c in fc.commands()]   # never reached the FC


def test_mavsdk_arm_is_refused_while_walking_and_allowed_after(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        action = ActionAsync(system)
        walk = asyncio.create_task(mg.walk(1.5))
        await mg.wait_for_state(SupervisorState.WALKING, 5.0)
        with pytest.raises(ActionError) as denied:
            await action.arm()
        await walk
        await action.arm()                            # forwarded: the FC answered
        return denied.value

    denied = run_script(port, body)
    assert denied.result.name == "COMMAND_DENIED"     # our ack, on the FC's behalf
    assert [c.command for c in fc.commands()].count(400) >= 1


def test_gripper_while_walking_fails_in_mavsdk(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        walk = asyncio.create_task(mg.walk(1.0))
        await mg.wait_for_state(SupervisorState.WALKING, 5.0)
        with pytest.raises(GripperError):
            await GripperAsync(system).grab(1)
        await walk
        return [t for t in mg.texts if "DO_GRIPPER DENIED" in t]

    texts = run_script(port, body)
    assert texts and "walking" in texts[0]


def test_flight_through_the_companion_with_the_fc_stub():
    """End to end, no fakes: the FC stub on TCP, the companion's router and component, and a
    MAVSDK script on UDP. MAVSDK flies through the router as it would directly, and the
    companion follows the flight in its state."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from foundation.params import load_robot
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.params_store import FcParams
    from mav_sim_stub.fc.runner import SimLoop
    from mav_sim_stub.fc.server import RealTimeServer
    from mav_sim_stub.rigid_body import RigidBodyVehicle

    robot = load_robot()
    veh = RigidBodyVehicle(robot)
    server = RealTimeServer(SimLoop(FlightController(veh, FcParams.load(), robot=robot), veh),
                            ["tcp:127.0.0.1:0"])
    router = Router()
    comp = CompanionComponent(Supervisor(), named_values_rate_hz=10)
    port = free_udp_port()
    try:
        server.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{server.endpoints[0].port}")
        router.add_endpoint("scripts", f"udpout:127.0.0.1:{port}")
        comp.attach(router)
        router.start()

        async def body(system, mg):
            tel, act = TelemetryAsync(system), ActionAsync(system)
            for _ in range(100):
                if await vehicle_ready(tel):        # healthy, and MAVSDK knows it is ArduPilot
                    break
                await asyncio.sleep(0.1)
            await act.arm()
            await act.set_takeoff_altitude(2.0)
            await act.takeoff()
            await mg.wait_for_state(SupervisorState.IN_FLIGHT, 10.0)
            with pytest.raises(CommandDenied) as in_air:
                await mg.walk(1.0)
            await asyncio.sleep(3.0)
            alt = (await tel.position()).relative_altitude_m
            await act.land()
            await mg.wait_for_state(SupervisorState.ON_GROUND, 30.0)   # touchdown, auto-disarm
            return alt, in_air.value, list(mg.texts)

        alt, in_air, texts = run_script(port, body)
    finally:
        router.stop()
        server.stop()
    assert 1.5 < alt < 2.5
    assert "in the air" in in_air.reason
    for expected in ("state ARMING", "state IN_FLIGHT", "state LANDING", "touchdown", "state LANDED",
                     "state ON_GROUND"):
        assert expected in texts, (expected, texts)


def test_stop_and_stand_cancels_a_running_walk(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        walk = asyncio.create_task(mg.walk(3.0, gait="gallop"))
        await mg.wait_for_state(SupervisorState.WALKING, 5.0)
        await mg.stop_and_stand()                      # two commands to 1/191 at once
        with pytest.raises(CommandCancelled) as cancelled:
            await walk
        await mg.wait_for_state(SupervisorState.ON_GROUND, 2.0)   # MORPHOGEAR_STATUS comes at 5 Hz
        return cancelled.value

    cancelled = run_script(port, body)
    assert cancelled.result == MavResult.CANCELLED and "STOP_AND_STAND" in cancelled.reason
    assert any(isinstance(a, StopGait) for a in executor.actions)



async def _until_status_shows(mg, fault: bool, timeout_s: float = 5.0) -> None:
    async with mg._changed:
        await asyncio.wait_for(mg._changed.wait_for(
            lambda: mg.status is not None and bool(mg.status.faults & P.Faults.SERVO_FAULT) == fault), timeout_s)


def test_a_walk_waits_for_a_servo_fault_to_clear_when_asked_to(vehicle):
    """A servo fault that passes (feedback missing for a few ticks, e.g. right after a landing
    on a loaded computer): sent once, the walk is refused with the reason; with ready_wait_s,
    it waits for a status that shows the fault gone and then walks, once."""
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        comp.servo_fault("servo 12: 25 ticks without feedback")
        await _until_status_shows(mg, True)
        with pytest.raises(CommandDenied) as once:
            await mg.walk(0.1)
        mg.ready_wait_s = 5.0
        clear = threading.Timer(1.0, comp.servo_fault_cleared)
        clear.start()
        t0 = time.monotonic()
        await mg.walk(0.1)
        return once.value, time.monotonic() - t0

    once, elapsed = run_script(port, body)
    assert once.result == MavResult.DENIED and once.reason.endswith(P.REFUSAL_SERVO_FAULT)
    assert len([a for a in executor.actions if isinstance(a, StartGait)]) == 1     # the second walk only
    assert elapsed >= 0.9                             # it waited for the fault to clear


def test_a_fault_that_stays_ends_the_wait_with_the_refusal_and_its_reason(vehicle):
    fc, executor, comp, port = vehicle

    async def body(system, mg):
        mg.ready_wait_s = 1.5
        comp.servo_fault("servo 12: hardware error")
        await _until_status_shows(mg, True)
        t0 = time.monotonic()
        with pytest.raises(CommandDenied) as stays:
            await mg.walk(0.1)
        return stays.value, time.monotonic() - t0

    stays, elapsed = run_script(port, body)
    assert stays.reason.endswith(P.REFUSAL_SERVO_FAULT)
    assert 1.4 <= elapsed < 6.0                       # the bound, then the refusal with its reason
    assert not any(isinstance(a, StartGait) for a in executor.actions)


class _Refusals:
    """A client's ``command`` faked: refuses with the queued reasons (None: accepts), and a
    status source: after each refusal, one status with the fault still on, then one clear."""

    def __init__(self, mg, reasons, fault_after_refusal=True):
        self.mg, self.reasons, self.ids, self.fault = mg, list(reasons), [], fault_after_refusal

    async def command(self, command, params):
        self.ids.append(params[6])            # 0: command() gives it a fresh request id
        reason = self.reasons.pop(0)
        if reason is None:
            return 0
        if self.fault:
            await self.mg._take_status(_status(P.Faults.SERVO_FAULT))

        async def later():
            await asyncio.sleep(0.05)
            await self.mg._take_status(_status(P.Faults.NONE))
        asyncio.get_running_loop().create_task(later())
        raise CommandDenied(command, MavResult.DENIED, reason)


def _status(faults):
    return P.CompanionStatus(
        time_s=1.0, state=SupervisorState.ON_GROUND, faults=faults, motion="standing", gait=None, phase=0.0,
        cycle=0, cycles_total=0, walked_m=0.0, command=0, progress_pct=0, joints_rad=((0.0, 0.0, 0.0),) * 4,
        joint_loads=((0.0, 0.0, 0.0),) * 4, grippers_rad=(0.0,) * 4, grippers=(GripperState.OPEN,) * 4,
        feet_in_contact=(True,) * 4, feet_loaded=(True,) * 4, ground=None, external_pose_fresh=False)


@pytest.mark.parametrize("reasons,tries,raises", [
    ([f"walk refused: {P.REFUSAL_SERVO_FAULT}", None], 2, False),
    ([f"walk refused: {P.REFUSAL_STARTING_UP}", f"walk refused: {P.REFUSAL_STARTING_UP}", None], 3, False),
    (["", None], 2, False),                                        # reason lost, the status showed the fault
    (["walk refused: in the air", None], 1, True),                 # does not pass by itself
])
def test_which_refusals_are_asked_again_each_as_a_new_request(reasons, tries, raises):
    """Each new try goes out without a request id, so command() gives it a fresh one: the
    companion's window would answer the old id with the same refusal."""
    async def main():
        mg = MorphoGearClient(None, ready_wait_s=3.0)
        mg._changed = asyncio.Condition()
        await mg._take_status(_status(P.Faults.NONE))
        fake = _Refusals(mg, reasons)
        mg.command = fake.command
        if raises:
            with pytest.raises(CommandDenied):
                await mg.walk(0.1)
        else:
            await mg.walk(0.1)
        return fake.ids
    ids = asyncio.run(asyncio.wait_for(main(), 10.0))
    assert ids == [0.0] * tries


def test_a_lost_reason_without_a_fault_in_the_status_is_not_asked_again():
    async def main():
        mg = MorphoGearClient(None, ready_wait_s=3.0)
        mg._changed = asyncio.Condition()
        await mg._take_status(_status(P.Faults.NONE))
        fake = _Refusals(mg, ["", None], fault_after_refusal=False)
        mg.command = fake.command
        with pytest.raises(CommandDenied):
            await mg.walk(0.1)
        return fake.ids
    assert len(asyncio.run(asyncio.wait_for(main(), 10.0))) == 1


@pytest.mark.parametrize("takeoff_pose,tries", [(True, 2), (False, 1)])
def test_prepare_takeoff_waits_out_a_servo_fault_and_a_plain_stop_does_not(takeoff_pose, tries):
    """A servo fault already holds the safe stance, so a plain STOP_AND_STAND refused for it
    has nothing left to do; a prepare takeoff (takeoff pose, grippers open) still has."""
    async def main():
        mg = MorphoGearClient(None, ready_wait_s=3.0)
        mg._changed = asyncio.Condition()
        await mg._take_status(_status(P.Faults.NONE))
        fake = _Refusals(mg, [f"stop and stand refused: {P.REFUSAL_SERVO_FAULT_HOLDING}", None])
        mg.command = fake.command
        call = mg.prepare_takeoff if takeoff_pose else mg.stop_and_stand
        if tries == 1:
            with pytest.raises(CommandDenied):
                await call()
        else:
            await call()
        return fake.ids
    assert len(asyncio.run(asyncio.wait_for(main(), 10.0))) == tries


def test_a_lost_reason_after_the_wait_says_what_the_status_showed():
    """A refusal whose STATUSTEXT was lost, with the servo fault still on when the wait ends,
    names what the status showed rather than an empty reason."""
    async def main():
        mg = MorphoGearClient(None, ready_wait_s=0.3)
        mg._changed = asyncio.Condition()
        await mg._take_status(_status(P.Faults.NONE))
        fake = _Refusals(mg, [""] * 50)
        fake_later = fake.command

        async def command(c, params):       # the fault stays: every later status shows it
            try:
                return await fake_later(c, params)
            finally:
                await mg._take_status(_status(P.Faults.SERVO_FAULT))
        mg.command = command
        with pytest.raises(CommandDenied) as denied:
            await mg.walk(0.1)
        return denied.value
    denied = asyncio.run(asyncio.wait_for(main(), 10.0))
    assert "reason lost" in denied.reason and "servo fault" in denied.reason
