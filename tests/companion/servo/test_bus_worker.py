"""companion.servo.worker.BusWorker: the bus's transactions on an I/O thread, in order, with
the tick's errors raised in the tick (a fake bus stands in for the driver; the real driver on
the emulator's pty runs under it in tests/e2e/test_servo_io_thread.py)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from companion.servo.faults import ServoLimitError, ServoPortError, ServoReplyLate, ServoTimeout
from companion.servo.worker import BusWorker


class FakeBus:
    def __init__(self):
        self.calls: list[tuple[str, str]] = []
        self.stats = {"retries": 0, "cycles": 0}
        self.gate = threading.Event()
        self.gate.set()
        self.fail_next_write = False
        self.fail_health = False
        self.fail_feedback = False
        self.closed_after: list[str] | None = None
        self.reading = 0
        self.last_goals_ticks = {11: 2048}

    def _log(self, what):
        self.calls.append((threading.current_thread().name, what))

    def goals_to_ticks(self, legs, grips):
        if np.max(np.abs(legs)) > 3.0:
            raise ServoLimitError(11, "hip_yaw", float(np.max(legs)), -1.0, 1.0)
        return {11: float(legs[0, 0])}          # (a stand-in for the ticks: the first goal)

    def write_ticks(self, ticks):
        self._log(f"write {ticks[11]:g}")
        if self.fail_next_write:
            self.fail_next_write = False
            raise ServoPortError("write failed")

    def request_feedback(self, include_grippers=True):
        self.reading += 1
        self._log(f"request {self.reading}")

    def collect_feedback(self):
        self.gate.wait(5.0)
        self._log(f"collect {self.reading}")
        if self.fail_feedback:
            raise ServoTimeout(14, "no status packet")
        return f"feedback {self.reading}"

    def request_health(self, ids=None):
        self._log("request health")

    def collect_health(self):
        if self.fail_health:
            raise ServoTimeout(12, "no status packet")
        return ["health"]

    def read_health(self, ids=None):
        self._log("read health")
        raise ServoTimeout(13, "no status packet")

    def reboot(self, sid):
        self._log(f"reboot {sid}")

    def close(self):
        self.closed_after = [c for _, c in self.calls]


def goals(x: float) -> np.ndarray:
    return np.full((4, 3), x)


@pytest.fixture
def bus():
    fake = FakeBus()
    w = BusWorker(fake, collect_wait_s=0.05).start()
    yield fake, w
    w.close()


def test_transactions_run_in_order_on_the_io_thread(bus):
    fake, w = bus
    w.write_goals(goals(0.1), np.zeros(4))
    w.request_feedback()
    assert w.pending_read == "positions"
    assert w.collect_feedback() == "feedback 1"
    assert w.pending_read is None
    w.write_goals(goals(0.2), np.zeros(4))
    w.reboot(12)                                       # a blocking call: queued, waited for
    assert [c for _, c in fake.calls] == ["write 0.1", "request 1", "collect 1", "write 0.2", "reboot 12"]
    assert {t for t, _ in fake.calls} == {"servo-io"}
    assert w.stats["cycles"] == 0 and "io_lag_ms" in w.stats and w.stats["late_collects"] == 0
    assert w.last_goals_ticks == {11: 2048}           # the driver's attributes read through


def test_held_writes_and_requests_wait_for_the_release_and_keep_their_order(bus):
    fake, w = bus
    w.hold()
    w.write_goals(goals(0.1), np.zeros(4))
    w.request_feedback()
    time.sleep(0.05)
    assert fake.calls == []                             # the I/O thread was not woken
    w.release()                                         # the tick's work is done
    assert w.collect_feedback() == "feedback 1"
    w.write_goals(goals(0.2), np.zeros(4))              # still holding: held again
    w.reboot(12)                                        # a blocking call sends what is held first
    assert [c for _, c in fake.calls] == ["write 0.1", "request 1", "collect 1", "write 0.2", "reboot 12"]
    w.hold(False)
    w.write_goals(goals(0.3), np.zeros(4))
    w.reboot(13)
    assert [c for _, c in fake.calls][-2:] == ["write 0.3", "reboot 13"]


def test_a_goal_out_of_limits_raises_in_the_tick_and_nothing_is_sent(bus):
    fake, w = bus
    with pytest.raises(ServoLimitError):
        w.write_goals(goals(5.0), np.zeros(4))
    w.reboot(1)                                         # everything queued before it is done
    assert [c for _, c in fake.calls] == ["reboot 1"]


def test_a_transmit_failure_is_raised_by_the_next_write(bus):
    fake, w = bus
    fake.fail_next_write = True
    w.write_goals(goals(0.1), np.zeros(4))              # queued: its failure comes later
    w.reboot(1)                                         # the write has run by now
    with pytest.raises(ServoPortError, match="write failed"):
        w.write_goals(goals(0.2), np.zeros(4))
    w.reboot(1)
    w.write_goals(goals(0.3), np.zeros(4))              # raised once, not again
    assert [c for _, c in fake.calls].count("write 0.2") == 1   # the second write was still sent


def test_replies_not_in_fail_that_read_and_are_never_taken_for_the_next(bus):
    fake, w = bus
    fake.gate.clear()                                   # the I/O thread waits for replies
    w.request_feedback()
    t0 = time.monotonic()
    with pytest.raises(ServoTimeout, match="not in 50 ms after the tick asked"):
        w.collect_feedback()
    assert 0.04 < time.monotonic() - t0 < 1.0
    assert w.stats["late_collects"] == 1
    w.request_feedback()                                # the next tick asks again
    fake.gate.set()
    assert w.collect_feedback() == "feedback 2"        # its own replies, not the late first ones


def test_a_late_read_is_a_reply_late_and_one_that_then_fails_on_the_line_is_said_next(bus):
    fake, w = bus
    fake.gate.clear()
    fake.fail_feedback = True
    w.request_feedback()
    with pytest.raises(ServoReplyLate):                 # not in yet: late, nothing known of the line
        w.collect_feedback()
    fake.gate.set()                                     # the late read now fails on the line: servo 14
    time.sleep(0.05)
    fake.gate.clear()
    fake.fail_feedback = False
    w.request_feedback()
    with pytest.raises(ServoTimeout, match="servo 14") as info:   # late again: the line's failure is said
        w.collect_feedback()
    assert not isinstance(info.value, ServoReplyLate)
    fake.gate.set()
    w.request_feedback()
    assert w.collect_feedback() == "feedback 3"         # the line works: no old failure raised


def test_a_failed_read_and_a_failed_blocking_call_raise_in_the_caller(bus):
    fake, w = bus
    fake.fail_health = True
    w.request_health([12])
    with pytest.raises(ServoTimeout, match="servo 12"):
        w.collect_health()
    with pytest.raises(ServoTimeout, match="servo 13"):
        w.read_health([13])


def test_a_second_request_without_a_collect_is_refused_and_a_blocking_call_drops_the_pending_one(bus):
    fake, w = bus
    w.request_feedback()
    with pytest.raises(ServoPortError, match="already pending"):
        w.request_feedback()
    w.reboot(3)
    assert w.pending_read is None
    with pytest.raises(ServoPortError, match="no positions read is pending"):
        w.collect_feedback()


def test_close_finishes_what_is_queued_then_closes_the_bus():
    fake = FakeBus()
    w = BusWorker(fake).start()
    for i in range(20):
        w.write_goals(goals(i / 10), np.zeros(4))
    w.close()
    # the newest goals reach the bus before it closes (older ones still queued are superseded)
    assert fake.closed_after is not None and fake.closed_after[-1] == "write 1.9"
    assert len(fake.closed_after) + w.stats["goals_superseded"] == 20


def test_not_started_it_calls_the_bus_on_the_callers_thread():
    fake = FakeBus()
    w = BusWorker(fake)
    w.write_goals(goals(0.1), np.zeros(4))
    w.request_feedback()
    assert w.collect_feedback() == "feedback 1"
    assert {t for t, _ in fake.calls} == {threading.current_thread().name}


def test_a_bad_collect_wait_is_refused():
    with pytest.raises(ValueError, match="collect_wait_s"):
        BusWorker(FakeBus(), collect_wait_s=-1.0)


def test_the_io_thread_never_falls_behind_goals_superseded_and_a_read_given_up_on_is_not_sent():
    fake = FakeBus()
    w = BusWorker(fake, collect_wait_s=0.01).start()
    try:
        fake.gate.clear()                             # the first read's replies do not come
        w.request_feedback()
        with pytest.raises(ServoTimeout):
            w.collect_feedback()
        for i in range(5):                            # five ticks' goals queue behind it
            w.write_goals(goals(i / 10), np.zeros(4))
        w.request_feedback()                          # and a read the tick will give up on
        with pytest.raises(ServoTimeout):
            w.collect_feedback()
        fake.gate.set()
        w.reboot(1)                                   # everything before it is done
        calls = [c for _, c in fake.calls]
        assert calls == ["request 1", "collect 1", "write 0.4", "reboot 1"], calls
        assert w.stats["goals_superseded"] == 4 and w.stats["reads_skipped"] == 1
        assert w.stats["late_collects"] == 2
    finally:
        w.close()


def test_a_blocking_call_drops_a_pending_read_unsent_and_a_write_that_raises_anything_is_reported():
    fake = FakeBus()
    w = BusWorker(fake).start()
    try:
        hold = threading.Event()
        w._jobs.put(lambda: hold.wait(5.0))           # the thread is busy (a slow transaction)
        w.request_feedback()                          # a read queued behind it ...
        threading.Timer(0.05, hold.set).start()
        w.reboot(2)                                   # ... dropped by a blocking call: never sent
        assert [c for _, c in fake.calls] == ["reboot 2"]
        assert w.stats["reads_skipped"] == 1
        # an error that is not a ServoFault (a USB adapter unplugged: SerialException) does not
        # kill the thread; the next write raises it
        fake.write_ticks = lambda *a: (_ for _ in ()).throw(OSError("device disconnected"))
        w.write_goals(goals(0.2), np.zeros(4))
        w.reboot(3)
        with pytest.raises(OSError, match="disconnected"):
            w.write_goals(goals(0.3), np.zeros(4))
        w.reboot(4)                                   # the thread still answers
        assert [c for _, c in fake.calls][-1] == "reboot 4"
    finally:
        w.close()


def test_the_pause_runs_before_each_transaction_on_the_io_thread_and_reaches_the_driver():
    fake = FakeBus()
    handed = []
    fake.set_pause = handed.append
    paused = []
    w = BusWorker(fake, collect_wait_s=0.05).start()
    try:
        pause = lambda: paused.append(threading.current_thread().name)  # noqa: E731
        w.set_pause(pause)
        assert handed == [pause]                    # the driver calls it when reply bytes come in
        w.write_goals(goals(0.1), np.zeros(4))
        w.request_feedback()
        assert w.collect_feedback() == "feedback 1"
        w.reboot(12)
        assert paused == ["servo-io"] * 3           # the write, the read, the reboot
    finally:
        w.close()
