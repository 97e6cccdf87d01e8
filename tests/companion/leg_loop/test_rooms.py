"""The body's rooms on their own: the servo watch's read schedule and fault rules, the routine
player's ends, the trim gate's counts, the fixed-rate loop's deadlines."""

from __future__ import annotations

import numpy as np
import pytest

from companion.leg_loop.errors import BodyError
from companion.leg_loop.rate_loop import FixedRateLoop, LoopStats
from companion.leg_loop.routines import RoutinePlayer
from companion.leg_loop.servo_watch import ServoWatch
from companion.servo.interfaces import ServoHealth
from foundation.errors import MorphoGearError


class Told:
    """The component's callbacks, recorded."""

    def __init__(self):
        self.said = []

    def servo_fault(self, reason):
        self.said.append(("fault", reason))

    def servo_fault_cleared(self):
        self.said.append(("cleared",))

    def feet_loaded(self, n):
        self.said.append(("loaded", n))


def _watch(robot, **kw):
    told = Told()
    t = [0.0]
    return ServoWatch(robot, LoopStats(), clock=lambda: t[0], component=lambda: told, **kw), told, t


def test_a_fault_is_reported_once_after_n_failures_and_clears_after_m_good_reads(robot):
    w, told, _ = _watch(robot, fault_after_ticks=3, clear_after_reads=5)
    for _ in range(2):
        w.read_failed(MorphoGearError("timeout"))
    assert told.said == [] and w.stats.servo_errors == 2     # two lost replies are bus life (counted)
    for _ in range(4):
        w.read_failed(MorphoGearError("timeout"))
    assert told.said == [("fault", "timeout")]               # once, not on every failure
    for tick in range(4):
        w.took_positions(tick)
    assert w.fault == "timeout"                              # four good reads are not enough
    w.took_positions(4)
    assert w.fault is None and told.said[-1] == ("cleared",)


def test_late_replies_are_stale_feedback_and_a_fault_only_after_four_times_as_many_in_a_row(robot):
    from companion.leg_loop.servo_watch import LATE_FAULT_FACTOR
    from companion.servo.faults import ServoReplyLate

    w, told, _ = _watch(robot, fault_after_ticks=3)
    late = ServoReplyLate(None, "positions replies not in 1 ms")
    for _ in range(LATE_FAULT_FACTOR * 3 - 2):
        w.read_failed(late)
    w.health_failed(late)
    assert told.said == [] and w.stats.servo_errors == 11          # counted, no fault yet...
    assert w.read_failures == 0 and w.reads_on(20)                  # ...and no probing either
    w.took_positions(20)                                            # one good read ends the run
    for _ in range(LATE_FAULT_FACTOR * 3 - 1):
        w.read_failed(late)
    assert told.said == []
    w.read_failed(late)
    assert told.said and told.said[0][0] == "fault" and "12 reads in a row" in told.said[0][1]
    w2, told2, _ = _watch(robot, fault_after_ticks=3)
    for _ in range(3):                                              # a failure on the line: as before
        w2.read_failed(MorphoGearError("timeout"))
    assert told2.said == [("fault", "timeout")]


def test_a_late_read_between_good_ones_does_not_restart_the_run_that_clears_a_fault(robot):
    from companion.servo.faults import ServoReplyLate

    w, told, _ = _watch(robot, fault_after_ticks=3, clear_after_reads=5)
    for _ in range(3):
        w.read_failed(MorphoGearError("timeout"))
    assert told.said == [("fault", "timeout")]
    late = ServoReplyLate(None, "positions replies not in 1 ms")
    for tick in range(4):                   # a loaded computer: every other read comes in late
        w.took_positions(tick)
        w.read_failed(late)
    assert w.fault == "timeout"
    w.took_positions(4)                     # the fifth good read since the servo answered again
    assert w.fault is None and told.said[-1] == ("cleared",)
    w.read_failed(MorphoGearError("timeout"))   # a failure on the line does restart it
    assert w.good_reads == 0


def test_while_faulted_the_positions_are_only_probed(robot):
    w, _, _ = _watch(robot, fault_after_ticks=3, fault_probe_every=20, health_every=8)
    reads = [n for n in range(1, 101) if w.reads_on(n)]
    assert len(reads) == 100 - 100 // 8                       # every tick but the health ticks
    for _ in range(3):
        w.read_failed(MorphoGearError("timeout"))
    probes = [n for n in range(1, 101) if w.reads_on(n)]
    assert probes == [20, 60, 100]                            # every 20th tick, not a health tick


def test_a_hardware_error_is_a_fault_that_only_a_reboot_clears(robot):
    w, told, t = _watch(robot, clear_after_reads=2)
    sid = robot.servo(robot.leg_names[0], "hip_pitch").id
    assert not w.took_health([ServoHealth(sid, 12.0, 80.0, 0.0, 1 << 2)])
    assert told.said[-1] == ("fault", f"hardware error on servo {sid}: overheating")
    for tick in range(10):
        w.took_positions(tick)
    assert w.fault is not None                                # good reads do not clear it

    class Bus:
        def read_health(self, ids):
            return [ServoHealth(i, 12.0, 35.0, 0.0, 0) for i in ids]   # the knees: unloaded (in the air)

        def reboot(self, s):
            self.rebooted = s

        def torque_on(self, s):
            self.torque = s

    bus = Bus()
    w.reboot(7, sid, bus)
    with pytest.raises(BodyError, match="is rebooting"):
        w.check_reboot(sid)
    assert w.reboot_tick(bus) is None                         # still booting
    t[0] = 1.0
    token, ok, why = w.reboot_tick(bus)
    assert (token, ok, bus.torque) == (7, True, sid) and "rebooted, torque on" in why
    assert w.fault is None and told.said[-1] == ("cleared",)


def test_a_reboot_of_a_loaded_leg_is_refused_with_its_load(robot):
    w, _, _ = _watch(robot, load_threshold=0.08)
    sid = robot.servo(robot.leg_names[1], "hip_yaw").id

    class Bus:
        def read_health(self, ids):
            return [ServoHealth(i, 12.0, 35.0, -0.3, 0) for i in ids]

    with pytest.raises(BodyError, match=r"carries weight \(knee load 0.30 > 0.08\)"):
        w.reboot(1, sid, Bus())
    with pytest.raises(BodyError, match="no servo 99"):
        w.check_reboot(99)


def test_a_reboot_of_a_light_leg_the_body_stands_on_is_refused_unless_that_leg_is_lifted(robot):
    """Four feet share the weight unevenly: a stance leg's knee can read almost no load while
    the others carry the body; its torque off would hand it the weight it was sharing."""
    w, _, _ = _watch(robot, load_threshold=0.08)
    leg = robot.leg_names[1]
    sid = knee = robot.servo(leg, "knee").id

    class Bus:
        def __init__(self, loads, drop=None):
            self.loads, self.drop, self.rebooted = loads, drop, None

        def read_health(self, ids):
            return [ServoHealth(i, 12.0, 35.0, self.loads(i), 0) for i in ids if i != self.drop]

        def reboot(self, s):
            self.rebooted = s

    standing = Bus(lambda i: 0.02 if i == knee else 0.25)
    with pytest.raises(BodyError, match=r"stands under the body with the others \(knee load 0.02; loaded knees"):
        w.reboot(1, sid, standing)
    assert standing.rebooted is None
    lifted = Bus(lambda i: 0.02 if i == knee else 0.25)      # the same loads, the leg handed to manipulation
    w.reboot(2, sid, lifted, lifted_leg=leg)
    assert lifted.rebooted == sid
    w.rebooting = None
    other = Bus(lambda i: 0.02 if i == knee else 0.25)       # another leg lifted: this one still stands
    with pytest.raises(BodyError, match="stands under the body"):
        w.reboot(3, sid, other, lifted_leg=robot.leg_names[0])
    flying = Bus(lambda i: 0.01)                              # in the air: no knee loaded
    w.reboot(4, sid, flying)
    assert flying.rebooted == sid
    w.rebooting = None
    partial = Bus(lambda i: 0.01, drop=robot.servo(robot.leg_names[3], "knee").id)
    with pytest.raises(BodyError, match="could not all be read"):
        w.reboot(5, sid, partial)
    assert partial.rebooted is None


def test_health_reads_alternate_with_an_active_grippers(robot):
    w, _, _ = _watch(robot)
    grip = robot.servo(robot.leg_names[2], "gripper").id
    ids = [w.next_health_id([grip]) for _ in range(8)]
    assert ids[0::2] == [grip] * 4 and grip not in ids[1::2]
    assert len({w.next_health_id([]) for _ in range(16)}) == 16   # the round-robin covers the bus


def test_feet_loaded_is_said_when_the_count_changes_after_a_round(robot):
    w, told, _ = _watch(robot, load_threshold=0.08)
    knees = set(w.knee_ids)
    for _ in range(2):
        for _ in range(len(robot.servos)):
            sid = w.next_health_id([])
            w.took_health([ServoHealth(sid, 12.0, 35.0, 0.2 if sid in knees else 0.0, 0)])
    assert told.said == [("loaded", 4)]                       # once: the count did not change
    assert w.knees_loaded() == ([True] * 4, True)


class Plan:
    duration_s = 1.0

    def joints_at(self, t):
        return np.full((4, 3), t)


def test_a_routine_ends_on_time_and_an_interrupt_says_where_it_had_the_legs():
    t = [0.0]
    released, ends, progress = [], [], []
    p = RoutinePlayer(lambda: t[0], released.append, lambda tok, f: progress.append(f))
    assert not p.start(("routine", 1, Plan(), lambda *a: ends.append(a)), "walking")
    assert ends[-1] == (1, False, "the body is not standing still (walking)")
    assert p.start(("routine", 2, Plan(), lambda *a: ends.append(a)), "standing")
    t[0] = 0.4
    np.testing.assert_allclose(p.goals(), 0.4)
    assert progress[-1] == pytest.approx(0.38)
    t[0] = 0.5
    np.testing.assert_allclose(p.interrupt("stop"), 0.5)      # the stand starts from here
    assert ends[-1] == (2, False, "stopped") and released == [2]
    assert p.goals() is None and p.clock_pair is None
    assert p.start(("routine", 3, Plan(), lambda *a: ends.append(a)), "standing")
    t[0] = 1.6
    assert p.goals() is None and ends[-1] == (3, True, "")


def test_a_routine_waits_for_the_stance_and_fails_if_it_never_comes():
    t = [0.0]
    ends = []
    p = RoutinePlayer(lambda: t[0], lambda tok: None, lambda tok, f: None)
    item = ("routine", 4, Plan(), lambda *a: ends.append(a))
    assert not p.start(item, "moving")
    assert p.waiting_tick("moving") is None and ends == []
    assert p.waiting_tick("standing") is item                 # stood: it starts now
    assert not p.start(item, "moving")
    t[0] = 11.0
    assert p.waiting_tick("moving") is None
    assert ends[-1] == (4, False, "the legs did not settle into stance (moving)")


def test_the_loop_counts_a_late_tick_and_skips_ahead_instead_of_bursting():
    t = [0.0]
    starts = []
    stats = LoopStats()
    loop = FixedRateLoop(None, 0.005, stats, clock=lambda: t[0], sleep=lambda s: t.__setitem__(0, t[0] + s),
                         on_error=lambda text: None)

    def tick():
        starts.append(t[0])
        t[0] += 0.02 if len(starts) == 3 else 0.001             # the third tick takes 4 periods
        if len(starts) == 8:
            loop._stop.set()

    loop.tick = tick
    loop.run()
    assert stats.deadline_misses == 1
    gaps = np.diff(starts)
    assert gaps[2] == pytest.approx(0.02)                       # no burst of catch-up ticks after it
    assert np.all(gaps[3:] == pytest.approx(0.005))


def test_the_loop_sleeps_to_each_absolute_deadline_whatever_delays_it_before_the_sleep():
    # a delay between the tick's end and the sleep (the interpreter lock handed to a thread the
    # tick woke) must not move the wake-up: the loop asks for the deadline, not for a duration
    t = [0.0]
    asked, starts = [], []
    stats = LoopStats()

    def sleep_until(until):
        t[0] += 0.0015                       # taken from the loop before it gets to sleep
        asked.append(until)
        t[0] = max(t[0], until)

    loop = FixedRateLoop(None, 0.005, stats, clock=lambda: t[0], sleep=None, on_error=lambda text: None,
                         sleep_until=sleep_until)

    def tick():
        starts.append(t[0])
        t[0] += 0.001
        if len(starts) == 6:
            loop._stop.set()

    loop.tick = tick
    loop.run()
    assert asked == pytest.approx([0.005 * k for k in range(1, 7)])
    assert starts == pytest.approx([0.005 * k for k in range(6)])       # no tick late by the delay
    assert max(stats.lateness_s) == pytest.approx(0.0)
    # without one, the sleep is of what is left, read just before it (not at the tick's end)
    t[0], slept = 0.0, []
    loop2 = FixedRateLoop(None, 0.005, LoopStats(), clock=lambda: t[0],
                          sleep=lambda s: (slept.append(s), t.__setitem__(0, t[0] + s)), on_error=lambda text: None)
    t[0] = 0.0032
    loop2.sleep_until(0.005)
    assert slept == [pytest.approx(0.0018)] and t[0] == pytest.approx(0.005)
    loop2.sleep_until(0.004)                                           # already past: no sleep
    assert len(slept) == 1


def test_the_real_time_body_sleeps_with_the_absolute_sleep(robot, gait_params):
    from companion.leg_loop.body import Body
    from foundation import rt

    real = Body(robot, gait_params, bus=None)
    # the OS's absolute sleep where it has one (Linux), else what is left, read just before the sleep
    assert real.loop.sleep_until == (rt.absolute_sleep_until or real.loop._sleep_left)
    fake = Body(robot, gait_params, bus=None, clock=lambda: 0.0, sleep=lambda s: None)
    assert fake.loop.sleep_until == fake.loop._sleep_left            # a simulated clock: its own sleep


def test_a_tick_that_raises_is_reported_and_the_loop_goes_on():
    t = [0.0]
    errors, n = [], [0]
    stats = LoopStats()
    loop = FixedRateLoop(None, 0.005, stats, clock=lambda: t[0], sleep=lambda s: t.__setitem__(0, t[0] + s),
                         on_error=errors.append)

    def tick():
        n[0] += 1
        if n[0] == 2:
            raise RuntimeError("a bug")
        if n[0] == 4:
            loop._stop.set()

    loop.tick = tick
    loop.run()
    assert errors == ["control loop error: a bug"] and n[0] == 4


def test_the_landing_judges_foot_loads_by_the_robots_own_servo_models(robot, gait_params):
    from companion.leg_loop.body import Body

    body = Body(robot, gait_params, bus=None)
    leg = robot.leg_names[0]
    expected = tuple(robot.servo_models[robot.servo(leg, j).model].stall_torque_nm
                     for j in ("hip_yaw", "hip_pitch", "knee"))
    assert body.landing.joint_stall_nm == expected


def test_the_quiet_window_holds_a_thread_until_the_tick_starts_and_only_inside_the_window():
    import threading
    import time

    from companion.leg_loop.rate_loop import QuietWindow

    t = [10.0]
    q = QuietWindow(0.0015, clock=lambda: t[0])
    q.arm(10.005)                                   # the next tick is due in 5 ms
    q.wait_out()                                    # outside the window: no wait
    assert q.waits == 0
    t[0] = 10.004                                   # 1 ms before the deadline: inside it
    released = []

    def helper():
        q.wait_out()
        released.append(time.monotonic())

    th = threading.Thread(target=helper)
    th.start()
    time.sleep(0.0005)
    assert not released                             # still held: the tick has not started
    opened_at = time.monotonic()
    q.opened()
    th.join(1.0)
    assert released and released[0] >= opened_at and q.waits == 1
    q.wait_out()                                    # the tick has started: no wait
    assert q.waits == 1
    q.arm(10.005)
    t[0] = 10.0075                                  # the tick is 2.5 ms late, beyond the window
    q.wait_out()
    assert q.waits == 1
    q.quiet_s = 0.0                                 # no window
    t[0] = 10.0045
    q.wait_out()
    assert q.waits == 1


def test_the_quiet_window_wait_is_bounded_when_the_loop_stalls():
    import time

    from companion.leg_loop.rate_loop import QuietWindow

    q = QuietWindow(0.002)
    q.arm(time.monotonic() + 0.001)                 # due in 1 ms, and no tick ever starts
    t0 = time.monotonic()
    q.wait_out()
    waited = time.monotonic() - t0
    assert q.waits == 1 and 0.0015 < waited < 0.5   # the deadline and a millisecond, not forever


def test_the_loop_arms_the_quiet_window_before_each_sleep_and_opens_it_at_each_tick():
    t = [0.0]
    seen = []
    stats = LoopStats()
    loop = FixedRateLoop(None, 0.005, stats, clock=lambda: t[0], sleep=lambda s: t.__setitem__(0, t[0] + s),
                         on_error=lambda text: None)
    loop.quiet.quiet_s = 0.001

    def tick():
        seen.append((loop.quiet._start_by, loop.quiet._started.is_set()))
        t[0] += 0.001
        if len(seen) == 2:
            t[0] += 0.01                            # the second tick overruns: the next starts at once
        if len(seen) == 4:
            loop._stop.set()

    loop.tick = tick
    armed = []
    real_arm = loop.quiet.arm
    loop.quiet.arm = lambda d: (armed.append(d), real_arm(d))
    loop.run()
    assert all(s == (float("inf"), True) for s in seen)     # open while a tick runs
    # none after the overrun (no sleep there): its next tick ran at once
    assert armed == [pytest.approx(0.005), pytest.approx(0.021), pytest.approx(0.026)]
    assert loop.quiet._started.is_set()             # and open once the loop has stopped
