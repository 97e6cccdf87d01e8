"""The leg loop behind its messages: host and proxy on an in-process channel, a fake bus."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.leg_loop import messages as M
from companion.leg_loop.channel import local_pair
from companion.leg_loop.host import RECOVERED_S, WATCHDOG_S, LoopHost
from companion.leg_loop.legs import BodySpec
from companion.leg_loop.proxy import SILENT_AFTER_S, BodyProxy
from companion.servo.faults import ServoFault
from companion.servo.interfaces import JointFeedback, ServoHealth
from companion.supervisor import SetGripper, SetRotorAssist, StartGait, StopGait
from foundation.params import load_gait, load_robot


class EchoBus:
    """A servo bus whose servos are where they were told to go (a unit test's neighbour)."""

    def __init__(self, legs, grips, clock):
        self.legs, self.grips, self.clock = np.array(legs, float), np.array(grips, float), clock
        self._pending = None
        self.stats = {"retries": 0}

    def write_goals(self, legs_rad, grippers_rad):
        self.legs, self.grips = np.array(legs_rad, float), np.array(grippers_rad, float)

    def read_feedback(self, include_grippers=True):
        return JointFeedback(self.clock(), self.legs.copy(), self.grips.copy())

    def read_health(self, servo_ids=None):
        return [ServoHealth(i, 12.0, 35.0, 0.2, 0) for i in (servo_ids or [])]

    def request_feedback(self, include_grippers=True):
        self._pending = ("p", self.read_feedback())

    def collect_feedback(self):
        p, self._pending = self._pending, None
        return p[1]

    def request_health(self, servo_ids=None):
        self._pending = ("h", self.read_health(servo_ids))

    def collect_health(self):
        p, self._pending = self._pending, None
        return p[1]

    def set_torque(self, enabled):
        pass

    def close(self):
        pass


class Recorder:
    executor = None

    def __init__(self):
        self.done, self.faults, self.cleared, self.progressed, self.events = [], [], 0, [], []

    def motion_done(self, token, ok=True, reason=""):
        self.done.append((token, ok, reason))

    def progress(self, token, fraction):
        self.progressed.append((token, fraction))

    def servo_fault(self, reason):
        self.faults.append(reason)

    def servo_fault_cleared(self):
        self.cleared += 1

    def feet_loaded(self, count):
        pass

    def leg_event(self, event):
        self.events.append(event)

    def startup_return(self):
        self.events.append("startup_return")

    def set_gait_status(self, phase, walked_m):
        pass

    def set_joints(self, legs_rad):
        pass


class FakeAssist:
    def __init__(self):
        self.target, self.failure, self.asked = 0.0, "", []

    @property
    def engaged(self):
        return self.target > 0

    def ready(self):
        return self.target > 0

    def set(self, f, cut=False):
        self.asked.append((f, cut))
        self.target = 0.0 if cut else f


@pytest.fixture
def rig():
    robot, gait = load_robot(), load_gait()
    t = [0.0]
    clock = lambda: t[0]        # noqa: E731
    spec = BodySpec(robot=robot, gait=gait)
    from modes.walk.engine import GaitEngine

    stand = GaitEngine(robot, gait).standing_joints()
    bus = EchoBus(stand, np.full(4, robot.gripper.open_rad), clock)
    a, b = local_pair()
    host = LoopHost(spec.body(bus, clock=clock), a, clock=clock)
    proxy = BodyProxy(robot, gait, b, clock=clock)
    rec = Recorder()
    proxy.attach(rec)

    def step(n=1, heartbeat=True):
        for _ in range(n):
            t[0] += 0.005
            if heartbeat and round(t[0] / 0.005) % 10 == 0:
                proxy.watch()
            host.step()
            proxy.pump()

    host.startup()
    proxy.wait_started(1.0)
    return host, proxy, rec, step, t


def test_start_up_is_reported_and_ticks_carry_the_engines_state(rig):
    host, proxy, rec, step, _ = rig
    assert proxy.started.standing and proxy.startup_note == "standing"
    step(3)
    assert proxy.engine.state == "standing" and proxy.stats.ticks == 3
    assert proxy.feedback is not None and proxy.feedback.legs_rad.shape == (4, 3)
    np.testing.assert_allclose(proxy.engine.standing_feet(), host.body.engine.standing_feet())


def test_a_walk_goes_to_the_leg_loop_and_its_end_comes_back(rig):
    host, proxy, rec, step, _ = rig
    samples = []
    proxy.joint_listeners.append(lambda t, legs, contacts: samples.append(t))
    proxy.execute(StartGait(7, "trot", 0.0, 0.21, 1.0))
    step(20)
    assert proxy.engine.state in ("starting", "walking") and host.body.engine.state == proxy.engine.state
    for _ in range(2000):
        step()
        if rec.done:
            break
    assert rec.done == [(7, True, "")]
    assert rec.progressed and all(tok == 7 for tok, _ in rec.progressed)
    assert len(samples) > 100                 # the estimator got the joint samples (every 2nd tick)


def test_a_plan_the_leg_loop_refuses_fails_with_its_reason(rig):
    host, proxy, rec, step, _ = rig
    proxy.execute(StartGait(3, "canter_assisted", 0.0, 0.5, 1.0, rotor_assist=0.4))   # no rotors carry it
    step(2)
    assert rec.done and rec.done[0][0] == 3 and not rec.done[0][1] and rec.done[0][2]


def test_rotor_assist_stays_on_this_side_and_its_state_travels(rig):
    host, proxy, rec, step, _ = rig
    proxy.assist = FakeAssist()
    proxy.execute(SetRotorAssist(0.4))
    step(1)
    assert proxy.assist.asked == [(0.4, False)]
    assert host.assist.engaged and host.assist.ready() and host.assist.target == pytest.approx(0.4)
    with pytest.raises(Exception, match="no gripper 6"):
        proxy.execute(SetGripper(5, True))


def test_a_silent_supervisor_side_sends_the_legs_to_stance_and_it_is_reported(rig):
    host, proxy, rec, step, t = rig
    proxy.execute(StartGait(4, "trot", 0.0, 0.42, 1.0))
    step(60)
    assert host.body.engine.state in ("starting", "walking")
    step(int((WATCHDOG_S + 0.1) / 0.005), heartbeat=False)     # the supervisor side says nothing
    assert any("supervisor side silent" in f for f in rec.faults)
    assert host.body.engine.state in ("moving", "standing", "halted")
    step(int((RECOVERED_S + 0.2) / 0.005))                      # heartbeats again for a second
    assert rec.cleared == 1


def test_the_watchdog_waits_for_the_supervisor_side_to_start(rig):
    """The supervisor side's router starts after the leg loop stands; on a busy computer that
    takes more than the watchdog's second, and it is no silence of a running side."""
    host, proxy, rec, step, t = rig
    step(int((WATCHDOG_S + 1.0) / 0.005), heartbeat=False)     # no word from it yet
    assert not rec.faults and host.body.engine.is_standing
    step(20)                                                    # its first heartbeats arm the watchdog
    step(int((WATCHDOG_S + 0.1) / 0.005), heartbeat=False)
    assert any("supervisor side silent" in f for f in rec.faults)


def test_a_leg_loop_that_stops_ticking_is_a_servo_fault_once(rig):
    host, proxy, rec, step, t = rig
    step(5)
    t[0] += SILENT_AFTER_S + 0.1                                # nothing from the leg loop
    proxy.watch()
    proxy.watch()
    assert len([f for f in rec.faults if "leg loop not responding" in f]) == 1
    step(1)
    assert rec.cleared == 1


def test_a_start_up_error_comes_back_as_the_same_error():
    a, b = local_pair()
    robot, gait = load_robot(), load_gait()
    proxy = BodyProxy(robot, gait, b)
    a.send(M.StartFailed.of(ServoFault(7, "missing", "does not answer ping")))
    with pytest.raises(ServoFault, match="servo 7: missing: does not answer ping"):
        proxy.wait_started(0.5)


def test_messages_survive_pickling_as_a_pipe_carries_them(rig):
    import pickle

    host, proxy, rec, step, _ = rig
    got = []
    host.channel.send = lambda m: got.append(pickle.loads(pickle.dumps(m)))
    proxy.execute(StopGait(2))
    step(2)
    ticks = [m for m in got if isinstance(m, M.Tick)]
    assert ticks and ticks[-1].engine.joints_rad.shape == (4, 3) and math.isfinite(ticks[-1].time_s)


def test_measured_joints_are_given_out_only_while_fresh(rig):
    host, proxy, rec, step, t = rig
    step(4)
    assert proxy.feedback is not None
    t[0] += 0.2                                   # nothing read for 200 ms
    assert proxy.feedback is None


def test_unpickling_a_message_in_the_leg_loop_imports_nothing_new():
    """An import mid-run holds the interpreter: the leg loop's process must already have every
    module the messages it receives are made of (a first routine once stalled the loop for over
    a second importing the calibration's optimiser)."""
    import pickle
    import subprocess
    import sys

    from companion.calibration import RoutinePlan, RoutineTiming
    from companion.supervisor import StartGait
    from modes.walk.engine import GaitEngine

    eng = GaitEngine(load_robot(), load_gait())
    plan = RoutinePlan(eng.kin, eng.standing_feet(), RoutineTiming(move_s=1.2, hold_s=0.8, average_s=0.3))
    blobs = [pickle.dumps(m) for m in (M.PlayRoutine(1, plan), M.Execute(StartGait(2, "trot", 0.0, 0.42, 1.0)),
                                       M.Heartbeat(), M.Trim(0.01, 0.0))]
    code = ("import pickle, sys\nimport companion.leg_loop.host\nbefore = set(sys.modules)\n"
            "for b in sys.stdin.buffer.read().split(b'\\0SEP\\0'):\n    pickle.loads(b)\n"
            "print(sorted(set(sys.modules) - before))\n")
    p = subprocess.run([sys.executable, "-c", code], input=b"\0SEP\0".join(blobs), capture_output=True, timeout=60)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert p.stdout.decode().strip() == "[]", p.stdout.decode()


def test_the_leg_loop_process_runs_its_threads_with_the_slice_asked_for(robot, gait_params):
    """--loop-slice-us: every thread of the leg loop's process (the 200 Hz loop among them) has
    the slice; one the kernel does not accept fails the start-up with the reason."""
    from companion.leg_loop.legs import BusSpec, ProcessLegs
    from foundation import rt
    from foundation.rt import RealTimeError
    from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator

    if rt._thread_slice_ns() is None:
        pytest.skip("this kernel shows no EEVDF slice in /proc (custom slices need Linux 6.12+)")
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False)
    path = emu.start()
    try:
        refused = ProcessLegs(BodySpec(robot, gait_params), BusSpec(path), slice_us=20.0)
        with pytest.raises(RealTimeError, match="outside 100-100000 us"):
            refused.start()
        refused.close()
        legs = ProcessLegs(BodySpec(robot, gait_params), BusSpec(path), slice_us=300.0)
        try:
            legs.start()
            import os
            from pathlib import Path

            tasks = Path(f"/proc/{legs.pid}/task")
            slices = {}
            for task in os.listdir(tasks):
                for line in (tasks / task / "sched").read_text().splitlines():
                    if line.startswith("se.slice"):
                        slices[task] = int(line.split(":")[1])
            assert len(slices) >= 2 and set(slices.values()) == {300_000}, slices
        finally:
            legs.close()
    finally:
        emu.stop()


def test_a_leg_loop_started_again_out_of_stance_has_the_supervisor_send_the_legs_back(rig):
    """A new leg loop process (the old one ended) reports that it holds the measured pose: the
    proxy tells the supervisor side, which sends the legs to stance and guards the return, as
    at the companion's own start. One that starts standing, or settling near stance, does not."""
    host, proxy, rec, step, _ = rig
    proxy.take(M.Started(note="standing", offset_m=0.0, standing=True))
    proxy.take(M.Started(note="returning to stance from the measured pose", offset_m=0.004, standing=False))
    assert "startup_return" not in rec.events
    proxy.take(M.Started(note="out of stance: ...", offset_m=0.08, standing=False, holding=True))
    assert rec.events.count("startup_return") == 1


def test_the_ticks_carry_the_drivers_count_of_stale_replies(rig):
    host, proxy, rec, step, _ = rig
    host.body.bus.stats = {"retries": 1, "stale_replies": 3}
    step(2)
    assert proxy.stats.bus_stale_replies == 3 and proxy.stats.bus_retries == 1
