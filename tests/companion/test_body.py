"""The body: supervisor actions -> gait engine -> the real Dynamixel driver -> emulator on a pty."""

import dataclasses
import math
import os
import time

import numpy as np
import pytest

from companion.leg_loop.body import STARTUP_GUARD_FOOT_M, Body, BodyError
from companion.servo.driver import DynamixelBus
from companion.supervisor import (
    HaltAndStand,
    MoveLimb,
    MoveToPose,
    Pose,
    SetGripper,
    SetRotorAssist,
    StartGait,
    StopGait,
)
from foundation.rt import RealTimeError
from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator
from modes.walk.engine import GaitError


class Recorder:
    """Stands in for the companion component: records the body's callbacks."""

    executor = None

    def __init__(self):
        self.done, self.faults, self.loaded = [], [], []

    def motion_done(self, token, ok=True, reason=""):
        self.done.append((token, ok, reason))

    def progress(self, token, fraction):
        self.progress_calls = getattr(self, "progress_calls", 0) + 1

    def servo_fault(self, reason):
        self.faults.append(reason)

    def servo_fault_cleared(self):
        self.faults.append("cleared")

    def feet_loaded(self, count):
        self.loaded.append(count)

    def set_gait_status(self, phase, walked_m):
        self.walked_m = walked_m

    def set_joints(self, legs_rad):
        self.joints = legs_rad


@pytest.fixture
def rig(robot, gait_params, tmp_path, request):
    """Emulator, driver, body, recorder; ``indirect`` param True: the body's split reads."""
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False)
    path = emu.start()
    bus = DynamixelBus(robot, path, latency_timer_ms=8.0)
    try:
        bus.open()
        body = Body(robot, gait_params, bus, log_path=tmp_path / "joints.csv", min_assist_fraction=0.25,
                    split_reads=getattr(request, "param", False))
        rec = Recorder()
        body.attach(rec)
        yield emu, bus, body, rec
        body.close()
    finally:
        bus.close()
        emu.stop()


def ticks_until(body, pred, limit):
    """Let the body's real 200 Hz loop run until pred() (the emulator's servos move in real
    time, so the loop must too); ``limit`` is in ticks."""
    started = body._thread is not None
    if not started:
        body.start()
    try:
        deadline = time.monotonic() + limit * body.period_s + 2.0
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(0.01)
        raise AssertionError("condition not reached")
    finally:
        if not started:
            body.stop_loop()


def test_startup_moves_leg_by_leg_from_the_measured_pose(rig, robot):
    emu, bus, body, rec = rig
    what = body.startup()
    assert what.startswith("returning")          # the emulator's servos start at 2048 ticks
    assert body.startup_offset_m > STARTUP_GUARD_FOOT_M      # far: the supervisor guards it
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    time.sleep(0.5)       # the servos catch up with the last goals
    fb = bus.read_feedback()
    assert np.allclose(fb.legs_rad, body.engine.standing_joints(), atol=math.radians(0.5))


def test_stand_during_the_startup_return_adopts_it_and_reports_its_end(rig, robot):
    """The supervisor's MoveToPose for the start-up return: no second plan (which would restart
    the leg-by-leg sequence), just a token that is done when the legs stand."""
    emu, bus, body, rec = rig
    assert body.startup().startswith("returning")
    body.start()
    try:
        time.sleep(0.1)
        plan = body.engine._segments[0]
        body.execute(MoveToPose(-1, Pose.STANCE))
        time.sleep(0.1)
        assert body.engine.state == "moving" and body.engine._segments[0] is plan and plan.k > 20
        ticks_until(body, lambda: (-1, True, "") in rec.done, 3000)
        assert body.engine.state == "standing"
    finally:
        body.stop_loop()


def test_out_of_stance_the_companions_start_up_holds_the_measured_pose_until_sent_to_stance(rig, robot):
    """The leg loop's start-up (hold_out_of_stance): legs far from stance stay where they were
    measured, however long the supervisor side takes to come up, so the supervisor's guard
    (arming refused while the legs return) covers the whole return; its MoveToPose(STANCE)
    then brings them back leg by leg and is done when they stand."""
    emu, bus, body, rec = rig
    what = body.startup(hold_out_of_stance=True)
    assert what.startswith("out of stance") and "returning to stance from the measured pose" in what
    ids = [sv.id for sv in robot.servos]                 # the 12 joints (the grippers have their own)
    before = {i: emu.read_register(i, "present_position") for i in ids}
    body.start()
    try:
        time.sleep(0.5)                                   # 100 ticks: nothing moves
        assert body.engine.state == "halted" and not rec.done
        after = {i: emu.read_register(i, "present_position") for i in ids}
        assert max(abs(after[i] - before[i]) for i in ids) <= 3, (before, after)
        body.execute(MoveToPose(-1, Pose.STANCE))
        time.sleep(0.2)
        assert body.engine.state == "moving"
        ticks_until(body, lambda: (-1, True, "") in rec.done, 3000)
        assert body.engine.state == "standing"
    finally:
        body.stop_loop()
    time.sleep(0.5)       # the servos catch up with the last goals
    assert np.allclose(bus.read_feedback().legs_rad, body.engine.standing_joints(), atol=math.radians(0.5))


def test_near_stance_the_companions_start_up_settles_at_once(rig, robot, monkeypatch):
    """Within STARTUP_GUARD_FOOT_M of stance (servo sag under load), the start-up does not wait
    for the supervisor (which guards only a real motion): it settles the legs at once."""
    emu, bus, body, rec = rig
    fb = bus.read_feedback()
    legs = body.engine.standing_joints().copy()
    legs[0, 0] += math.radians(1.3)          # one hip yaw, past the joint tolerance, the foot under 1 cm
    sag = dataclasses.replace(fb, legs_rad=legs)
    monkeypatch.setattr(bus, "read_feedback", lambda *a, **k: sag)
    what = body.startup(hold_out_of_stance=True)
    assert 0 < body.startup_offset_m <= STARTUP_GUARD_FOOT_M
    assert what == "returning to stance from the measured pose"
    body.start()
    try:
        ticks_until(body, lambda: body.engine.state == "standing", 1000)    # nobody sent it: by itself
    finally:
        body.stop_loop()


@pytest.mark.parametrize("rig", [False, True], ids=["blocking-reads", "split-reads"], indirect=True)
def test_walk_goes_on_the_wire_and_completes(rig, robot):
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    knee = robot.servo("right_front", "knee").id
    before = emu.goal_ticks(knee)
    body.execute(StartGait(token=7, gait="trot", direction_rad=0.0, distance_m=0.21, speed_fraction=1.0))
    ticks_until(body, lambda: (7, True, "") in rec.done, 4000)
    assert body.engine.state == "standing" and rec.walked_m == pytest.approx(0.21)
    assert getattr(rec, "progress_calls", 0) > 10
    # the knee's goal went over the wire while walking (it bends and comes back)
    assert emu.read_register(knee, "goal_position") == pytest.approx(before, abs=3)
    assert not rec.faults            # lost replies may happen on a loaded machine; no fault


def test_a_walk_to_legs_line_is_the_line_keepers_until_a_plain_walk(rig):
    _, _, body, _ = rig
    line = ((1.0, 2.0), (1.5, 2.0))
    body.execute(StartGait(4, "trot", 0.0, 0.5, 1.0, line_ne=line))
    assert body.walk_line == line            # companion.line_keeping.LineKeeper's line_source
    body.execute(StartGait(5, "trot", 0.0, 0.5, 1.0))
    assert body.walk_line is None


def test_bad_walk_fails_at_once_with_the_reason(rig):
    _, _, body, _ = rig
    with pytest.raises(GaitError, match="speed fraction"):
        body.execute(StartGait(3, "trot", 0.0, 1.0, 3.0))
    with pytest.raises(BodyError, match="rotor assist"):
        body.execute(SetRotorAssist(0.3))
    body.tick()
    assert body.engine.state == "standing"


def test_gripper_goal_reaches_the_servo(rig, robot):
    emu, bus, body, rec = rig
    body.startup()
    grip = robot.servo("left_front", "gripper").id
    body.execute(SetGripper(3, True))
    ticks_until(body, lambda: False if body.stats.ticks < 300 else True, 400)
    time.sleep(0.3)
    closed_ticks = round(2048 + robot.gripper.closed_rad * 4096 / (2 * math.pi))
    assert emu.goal_ticks(grip) == pytest.approx(closed_ticks, abs=2)
    fb = bus.read_feedback()
    assert fb.grippers_rad[3] == pytest.approx(robot.gripper.closed_rad, abs=math.radians(1))


def test_limb_move_and_stop(rig, robot):
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.execute(MoveLimb(11, 0, (0.36, 0.36, 0.28)))
    ticks_until(body, lambda: (11, True, "") in rec.done, 2000)
    time.sleep(0.5)
    fb = bus.read_feedback()
    foot = body.engine.kin.fk(fb.legs_rad)[0]
    assert np.linalg.norm(foot - np.array([0.36, 0.36, 0.28])) < 0.01
    body.execute(StopGait(12))
    ticks_until(body, lambda: any(d[0] == 12 for d in rec.done), 50)


def test_silent_servo_is_a_fault_then_halt_and_stand(rig, robot):
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.execute(StartGait(5, "gallop", 0.0, 1.0, 1.0))
    ticks_until(body, lambda: body.engine.state == "walking", 2000)
    sid = robot.servo("left_hind", "knee").id
    emu.silence(sid)
    t0 = time.monotonic()
    ticks_until(body, lambda: any(f"servo {sid}:" in f for f in rec.faults), 20)
    body.execute(HaltAndStand(6))
    emu.silence(sid, False)
    ticks_until(body, lambda: (6, True, "") in rec.done, 4000)
    assert (5, False, "halted") in rec.done
    assert time.monotonic() - t0 < 30
    assert "cleared" in rec.faults


class AssistStandIn:
    """The rotor-assist controller's interface as the body sees it (set / engaged / ready / failure)."""

    def __init__(self):
        self.calls, self.engaged, self.spun_up, self.failure = [], False, False, ""
        self.target = 0.0

    def set(self, weight_fraction, cut=False):
        self.calls.append((weight_fraction, cut))
        self.engaged = weight_fraction > 0
        self.target = 0.0 if cut else float(weight_fraction)

    def ready(self):
        return self.spun_up


def test_assisted_walk_waits_for_the_spin_up_and_fails_with_the_assist_reason(rig):
    _, _, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.assist = assist = AssistStandIn()
    body.execute(SetRotorAssist(0.4))
    body.execute(StartGait(token=8, gait="canter", direction_rad=0.0, distance_m=0.21, speed_fraction=1.0))
    for _ in range(40):
        body.tick()
    assert assist.calls == [(0.4, False)] and body.engine.state == "standing"   # held: not spun up
    assist.spun_up = True
    body.tick()
    assert body.engine.state != "standing"                                     # started
    ticks_until(body, lambda: (8, True, "") in rec.done, 4000)
    # a walk whose spin-up fails ends with the assist's reason
    assist.spun_up = False
    body.execute(StartGait(token=9, gait="canter", direction_rad=0.0, distance_m=0.21, speed_fraction=1.0))
    body.tick()
    assist.failure = "rotor assist: FC did not arm within 4 s"
    body.tick()
    assert (9, False, "rotor assist: FC did not arm within 4 s") in rec.done
    # a cut while a walk waits for the spin-up: the walk fails, it never starts on the legs alone
    assist.failure = ""
    body.execute(SetRotorAssist(0.4))
    body.execute(StartGait(token=10, gait="canter", direction_rad=0.0, distance_m=0.21, speed_fraction=1.0))
    body.tick()
    body.execute(SetRotorAssist(0.0, cut=True))
    assert assist.calls[-1] == (0.0, True)
    body.tick()
    assert (10, False, "rotor assist switched off before the spin-up") in rec.done
    assert body.engine.state == "standing"


def _record_reads(bus, body) -> list[tuple[int, str]]:
    """Wrap the real driver's reads so each logs (tick, "legs" | "grippers" | "health ID")."""
    reads: list[tuple[int, str]] = []
    real_feedback, real_health = bus.read_feedback, bus.read_health

    def feedback(include_grippers=False):
        reads.append((body.stats.ticks, "grippers" if include_grippers else "legs"))
        return real_feedback(include_grippers=include_grippers)

    def health(ids):
        reads.append((body.stats.ticks, f"health {ids[0]}"))
        return real_health(ids)

    bus.read_feedback, bus.read_health = feedback, health
    return reads


def test_no_tick_does_two_bus_reads_and_every_servo_is_still_read(rig):
    """A position SyncRead (2.4 ms at 1 Mbps) and a health read (1.7 ms) in one tick overrun the
    5 ms tick; the body gives a health tick no position read, and reads the grippers on ticks
    that do no health read."""
    emu, bus, body, rec = rig
    reads = _record_reads(bus, body)
    for _ in range(16 * body.watch.health_every):
        body.tick()
    per_tick: dict[int, list[str]] = {}
    for tick, what in reads:
        per_tick.setdefault(tick, []).append(what)
    assert max(len(v) for v in per_tick.values()) == 1, per_tick
    kinds = [v[0] for v in per_tick.values()]
    assert kinds.count("grippers") == 16
    assert {k for k in kinds if k.startswith("health")} == {f"health {s.id}" for s in body.robot.servos}
    assert kinds.count("legs") == 16 * body.watch.health_every - 32


def test_health_every_below_two_is_refused(robot, gait_params):
    with pytest.raises(ValueError, match="health_every"):
        Body(robot, gait_params, bus=None, health_every=1)


def test_rt_priority_runs_the_loop_thread_under_sched_fifo_or_is_refused(rig):
    emu, bus, body, rec = rig
    with pytest.raises(RealTimeError, match="outside SCHED_FIFO"):
        body.start(rt_priority=0)
    assert body._thread is None
    try:
        body.start(rt_priority=5)
    except RealTimeError as exc:            # an unprivileged user: refused, with the reason, not ignored
        assert "CAP_SYS_NICE" in str(exc) and body._thread is None
        return
    try:
        assert os.sched_getscheduler(body._thread.native_id) == os.SCHED_FIFO
        assert os.sched_getparam(body._thread.native_id).sched_priority == 5
        assert os.sched_getscheduler(0) == os.SCHED_OTHER     # only the loop thread, not the caller
        ticks = body.stats.ticks
        time.sleep(0.2)
        assert body.stats.ticks > ticks + 20
    finally:
        body.stop_loop()


def test_rt_priority_refused_without_the_privilege(robot, gait_params):
    """A process without CAP_SYS_NICE (as root: drop to nobody first) gets a RealTimeError naming
    the reason, and no loop runs."""
    code = (
        "import os, sys\n"
        "from foundation.params import load_robot, load_gait, default_params_dir\n"
        "from companion.leg_loop.body import Body\n"
        "from foundation.rt import RealTimeError\n"
        "d = default_params_dir()\n"
        "b = Body(load_robot(d / 'robot.toml'), load_gait(d / 'gait.toml'), bus=None)\n"
        "if os.geteuid() == 0:\n"
        "    os.setgid(65534); os.setuid(65534)\n"
        "try:\n"
        "    b.start(rt_priority=10)\n"
        "except RealTimeError as exc:\n"
        "    print('refused:', exc); sys.exit(0 if b._thread is None else 3)\n"
        "sys.exit(4)\n")
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SCHED_FIFO priority 10" in r.stdout and "CAP_SYS_NICE" in r.stdout


def test_straight_canter_needs_the_assist_engaged_not_only_declared(rig):
    _, _, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    # declared by the action but no rotor-assist controller: refused before anything moves
    with pytest.raises(GaitError, match="canter_assisted refused.*at least 0.25.*declares 0.00"):
        body.execute(StartGait(token=20, gait="canter_assisted", direction_rad=0.0, distance_m=0.42,
                               speed_fraction=1.0, rotor_assist=0.4))
    body.assist = assist = AssistStandIn()
    body.execute(SetRotorAssist(0.2))      # engaged below the minimum
    with pytest.raises(GaitError, match="declares 0.20"):
        body.execute(StartGait(token=21, gait="canter_assisted", direction_rad=0.0, distance_m=0.42,
                               speed_fraction=1.0, rotor_assist=0.4))
    body.execute(SetRotorAssist(0.4))
    assist.spun_up = True
    body.execute(StartGait(token=22, gait="canter_assisted", direction_rad=0.0, distance_m=0.42,
                           speed_fraction=1.0, rotor_assist=0.4))
    ticks_until(body, lambda: (22, True, "") in rec.done, 6000)


def test_straight_canter_stops_and_fails_when_the_assist_is_lost_mid_walk(rig):
    _, _, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.assist = assist = AssistStandIn()
    body.execute(SetRotorAssist(0.4))
    assist.spun_up = True
    body.execute(StartGait(token=30, gait="canter_assisted", direction_rad=0.0, distance_m=2.1,
                           speed_fraction=1.0, rotor_assist=0.4))
    ticks_until(body, lambda: body.engine.state == "walking", 3000)
    assist.failure = "rotor assist: FC link lost"
    ticks_until(body, lambda: any(d[0] == 30 for d in rec.done), 400)
    assert (30, False, "rotor assist: FC link lost during canter_assisted: stopping at the next hand-over, "
                       "standing") in rec.done
    ticks_until(body, lambda: body.engine.state == "standing", 6000)
    assert body.engine.status.distance_done_m < 1.0           # stopped early, not 2.1 m


@pytest.mark.parametrize("rig", [False, True], ids=["blocking-reads", "split-reads"], indirect=True)
def test_a_servo_that_stays_silent_does_not_slow_the_loop_or_the_safe_stance(rig, robot):
    """Regression (fault drill, issue 9): with a servo gone for good, every feedback read waited
    out the driver's timeouts and retries, so the 200 Hz loop ran at ~15 Hz and the safe-stance
    move after the fault took many times its planned duration. Once the fault is reported the
    feedback is only probed every ``fault_probe_every`` ticks."""
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.execute(StartGait(5, "trot", 0.0, 1.0, 1.0))
    ticks_until(body, lambda: body.engine.state == "walking", 2000)
    ticks_until(body, lambda: body.stats.ticks > 250, 400)       # mid-stride
    sid = robot.servo("left_hind", "knee").id
    emu.silence(sid)
    ticks_until(body, lambda: any(f"servo {sid}:" in f for f in rec.faults), 200)
    t0, n0 = time.monotonic(), body.stats.ticks
    body.execute(HaltAndStand(6))
    ticks_until(body, lambda: (6, True, "") in rec.done, 4000)
    rate_hz = (body.stats.ticks - n0) / (time.monotonic() - t0)
    assert rate_hz > 100, rate_hz          # 200 Hz nominal; ~15 Hz before the fix
    assert "cleared" not in rec.faults     # still silent: the fault stays
    emu.silence(sid, False)
    ticks_until(body, lambda: "cleared" in rec.faults, 400)      # the probe sees it come back


def test_halt_while_standing_completes(rig):
    """A fault while the robot stands: the halt's stand has (almost) nothing to do, and must
    still report done, or the supervisor waits for the safe stance forever."""
    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.execute(HaltAndStand(9))
    ticks_until(body, lambda: (9, True, "") in rec.done, 400)


def test_a_fault_clears_only_after_a_run_of_good_reads(rig, robot):
    """Regression (bus-noise drill, issue 9): the fault cleared on the first good read, so a bus
    that is bad but not dead flapped between fault and cleared and re-admitted walks between
    failures. Now ``clear_after_reads`` consecutive good reads are needed."""
    emu, bus, body, rec = rig
    body.startup()
    sid = robot.servo("right_front", "knee").id
    emu.silence(sid)
    for _ in range(body.watch.fault_after_ticks):
        body.tick()
    assert any(f"servo {sid}:" in f for f in rec.faults)
    # intermittent: one good read now and then is not a recovery
    for _ in range(6):
        emu.silence(sid, False)
        while body.stats.ticks % body.watch.fault_probe_every:      # to the next probe
            body.tick()
        body.tick()
        emu.silence(sid)
        for _ in range(body.watch.fault_after_ticks):
            body.tick()
    assert "cleared" not in rec.faults
    emu.silence(sid, False)
    for _ in range(200):
        before = body.watch.good_reads
        body.tick()
        if "cleared" in rec.faults:
            break
    assert rec.faults[-1] == "cleared"
    assert before == body.watch.clear_after_reads - 1       # not one good read earlier


def test_a_halt_after_the_bus_went_quiet_starts_from_the_last_goals_not_a_stale_reading(rig, robot):
    """Regression (fault drills, issue 9; the sim's goal-step check saw 0.27 rad in one tick):
    the halt after a servo fault stood up from the last feedback, which by then was
    fault_after_ticks or more old, so every goal jumped back to where the joints had been
    before the fault. With no fresh reading it now starts from the last goals."""
    emu, bus, body, rec = rig
    body.watch.fault_after_ticks = 10
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    body.execute(StartGait(5, "gallop", 0.0, 1.0, 1.0))
    for _ in range(150):                               # manual ticks: well into the stride
        body.tick()
    sid = robot.servo("left_hind", "knee").id
    emu.silence(sid)
    for _ in range(40):
        body.tick()
    assert any(f"servo {sid}:" in f for f in rec.faults)
    goals = body.engine.status.joints_rad.copy()
    stale = body.feedback.legs_rad.copy()
    assert np.max(np.abs(stale - goals)) > 0.1          # the reading is well behind the goals
    body.execute(HaltAndStand(6))
    body.tick()
    step = np.max(np.abs(body.engine.status.joints_rad - goals))
    assert step < 0.05, step                            # no jump back to the stale reading


def test_positions_every_second_tick_leave_the_health_reads_the_ticks_between(rig):
    emu, bus, body, rec = rig
    body.watch.feedback_every = 2
    reads = _record_reads(bus, body)
    n = 16 * body.watch.health_every
    for _ in range(n):
        body.tick()
    reads = [(t, "health" if w.startswith("health") else w) for t, w in reads]
    ticks = [t for t, _ in reads]
    assert len(ticks) == len(set(ticks))                       # at most one read a tick
    positions = [t for t, w in reads if w != "health"]
    assert positions == list(range(2, n + 1, 2))               # every even tick, none skipped
    assert all(t % 2 == 1 for t, w in reads if w == "health") and sum(w == "health" for _, w in reads) == 16
    assert sum(w == "grippers" for _, w in reads) == 16


def _record_bus_calls(bus, body) -> list[tuple[int, str]]:
    """Wrap every bus transaction so each logs (tick, method name[, what])."""
    calls: list[tuple[int, str]] = []
    for name in ("read_feedback", "read_health", "write_goals", "request_feedback", "collect_feedback",
                 "request_health", "collect_health"):
        real = getattr(bus, name)

        def wrapped(*a, _real=real, _name=name, **k):
            what = _name
            if _name.endswith("health") and a:
                what += f" {a[0][0]}"
            if _name.endswith("feedback") and k.get("include_grippers"):
                what += " +grippers"
            calls.append((body.stats.ticks, what))
            return _real(*a, **k)
        setattr(bus, name, wrapped)
    return calls


@pytest.mark.parametrize("feedback_every", [1, 2])
@pytest.mark.parametrize("rig", [True], ids=["split-reads"], indirect=True)
def test_split_reads_are_sent_at_a_tick_end_and_taken_at_the_next_start(rig, feedback_every):
    """Split reads: no tick waits for a reply; each tick takes what the tick before it asked
    for, first thing, and asks for the next tick's read last, after its goals went out."""
    emu, bus, body, rec = rig
    body.watch.feedback_every = feedback_every
    body.clock = lambda: float(body.stats.ticks)        # a tick's own number as its time
    stamps = []
    body.joint_listeners.append(lambda t, legs, contacts: stamps.append((body.stats.ticks, t)))
    calls = _record_bus_calls(bus, body)
    retries = bus.stats["retries"]
    n = 16 * body.watch.health_every
    for _ in range(n):
        body.tick()
    # nothing blocking, but for a collect's own fallback: a reply not all in within a fresh
    # packet timeout (the emulator's thread starved on a loaded machine) is read again the
    # blocking way, and counted; the tick's order is the same either way
    fallbacks = [c for c in calls if c[1].startswith("read_")]
    assert len(fallbacks) <= bus.stats["retries"] - retries, calls     # each one counted a retry
    calls[:] = [c for c in calls if not c[1].startswith("read_")]
    per_tick: dict[int, list[str]] = {}
    for tick, what in calls:
        per_tick.setdefault(tick, []).append(what)
    for tick in range(1, n + 1):
        seq = per_tick[tick]
        asked = [w for w in per_tick.get(tick - 1, []) if w.startswith("request_")]
        taken = [w for w in seq if w.startswith("collect_")]
        # what the last tick asked for is taken first, then the goals, then the next request
        assert [w.split()[0].replace("request_", "collect_") for w in asked] == taken, (tick, seq)
        assert seq[len(taken)] == "write_goals", (tick, seq)
        reads_next = body.watch.health_tick(tick + 1) or body.watch.reads_on(tick + 1)
        assert [w.startswith("request_") for w in seq[len(taken) + 1:]] == ([True] if reads_next else []), (tick, seq)
    requests = [(t + 1, w) for t, w in calls if w.startswith("request_")]
    health = {w.split()[1] for _, w in requests if "health" in w}
    assert health == {str(s.id) for s in body.robot.servos}          # every servo's health, in 16 reads
    positions = [t for t, w in requests if "feedback" in w]
    expected = [t for t in range(2, n + 2) if t % feedback_every == 0 and not body.watch.health_tick(t)]
    assert positions == expected
    assert sum("+grippers" in w for _, w in requests) == 16
    # the feedback reaches the estimator stamped with the time it was asked for (the tick before)
    assert stamps and all(t == tick - 1 for tick, t in stamps)
    assert body.stats.servo_errors == 0


@pytest.mark.parametrize("rig", [True], ids=["split-reads"], indirect=True)
def test_split_read_of_a_silent_servo_fails_its_tick_and_names_the_servo(rig, robot):
    emu, bus, body, rec = rig
    sid = robot.servo("left_front", "hip_pitch").id
    for _ in range(4):
        body.tick()
    emu.silence(sid)
    for _ in range(12):
        body.tick()
    assert body.stats.servo_errors >= 3
    assert any(f"servo {sid}:" in f for f in rec.faults), rec.faults


def test_split_reads_need_a_bus_that_can_split(robot, gait_params):
    class Blocking:
        def read_feedback(self, include_grippers=True): ...
        def read_health(self, servo_ids=None): ...
        def write_goals(self, legs, grips): ...

    with pytest.raises(ValueError, match="split_reads needs"):
        Body(robot, gait_params, Blocking(), split_reads=True)


def test_spin_wakes_early_but_never_starts_a_tick_early(rig):
    emu, bus, body, rec = rig
    body.spin_s = 0.001
    left = []                                                        # time left when the loop slept
    real_sleep_until = body.loop.sleep_until
    body.loop.sleep_until = lambda until: (left.append(until - body.clock()), real_sleep_until(until))
    body.start()
    time.sleep(0.3)
    body.stop_loop()
    assert len(left) > 20
    assert max(left) <= body.period_s - body.spin_s + 1e-6           # woke a spin early every time
    assert min(body.stats.lateness_s) >= 0.0                         # and spun to the deadline


def test_companion_refuses_a_spin_longer_than_it_may_be(tmp_path):
    from companion.app import CompanionApp, CompanionConfig

    with pytest.raises(ValueError, match="spin_us must be in 0..2000"):
        CompanionApp(CompanionConfig(spin_us=2500.0, servos=str(tmp_path / "none")))


def test_request_correction_reaches_the_engine_only_while_walking(rig):
    emu, bus, body, rec = rig
    body.request_correction(-0.01, 0.0)
    body.tick()
    assert body.stats.corrections == 0                       # standing: dropped, not queued
    body.execute(StartGait(token=3, gait="gallop", direction_rad=0.0, distance_m=0.42, speed_fraction=1.0))
    for _ in range(2000):
        body.tick()
        if body.engine.state == "walking":
            break
    body.request_correction(-0.01, 0.002)
    body.tick()
    assert body.stats.corrections == 1 and body.engine._correction == (-0.01, 0.002)
    body.request_correction(0.5, 0.0)                        # beyond the engine's bounds
    body.tick()
    assert body.stats.corrections_refused == 1 and body.engine._correction == (-0.01, 0.002)


def test_a_gripper_servo_rebooted_clears_its_latched_error_and_a_loaded_knee_is_refused(rig, robot):
    """SERVO_REBOOT's executor: a latched hardware error (overheating) on a gripper servo is a
    fault; rebooting that servo clears it (the emulator clears the latch, the torque comes back
    on) and the fault clears; a knee of a leg that carries the body is refused with the reason."""
    from companion.supervisor import RebootServo

    emu, bus, body, rec = rig
    body.startup()
    ticks_until(body, lambda: body.engine.state == "standing", 3000)
    grip = robot.servo(robot.leg_names[0], "gripper").id
    knee = robot.servo(robot.leg_names[1], "knee").id
    emu.set_overheat(grip)
    ticks_until(body, lambda: any(f"hardware error on servo {grip}" in f for f in rec.faults), 400)
    emu.set_overheat(grip, False)            # it cooled down: only the latch keeps the error
    # the emulator's servos carry no body (their load is their tracking error): the knee reads
    # as a standing robot's when the reboot reads it (the lockstep and e2e runs have the
    # physics' loads); its last round-robin reading (unloaded) is not what is judged
    from dataclasses import replace as _replace

    from companion.servo.interfaces import ServoHealth

    body.watch.latest[knee] = ServoHealth(knee, 12.0, 35.0, 0.0, 0)
    real_read = bus.read_health
    bus.read_health = lambda ids=None: [_replace(h, load_fraction=0.21) if h.servo_id == knee else h
                                        for h in real_read(ids)]
    body.execute(RebootServo(31, knee))
    ticks_until(body, lambda: any(d[0] == 31 for d in rec.done), 400)
    (done,) = [d for d in rec.done if d[0] == 31]
    assert done[1] is False and f"servo {knee} " in done[2] and "carries weight (knee load 0.21" in done[2]
    assert not bus.torque_enabled()[grip] and bus.torque_enabled()[knee]     # nothing was rebooted
    bus.read_health = real_read
    with pytest.raises(BodyError, match="no servo 99"):
        body.execute(RebootServo(32, 99))
    body.execute(RebootServo(33, grip))
    ticks_until(body, lambda: any(d[0] == 33 for d in rec.done), 400)
    assert (33, True, f"servo {grip} ({robot.leg_names[0]}.gripper) rebooted, torque on") in rec.done
    assert rec.faults[-1] == "cleared" and body.watch.fault is None
    assert bus.torque_enabled()[grip]
