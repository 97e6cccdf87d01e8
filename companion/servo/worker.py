"""The servo bus on an I/O thread of its own: the 200 Hz tick makes no system call on the port.

On a computer whose cores are busy, a write to the servos' port can return milliseconds late:
the tty layer hands the bytes to a kernel worker thread that runs at normal priority, and the
writer waits behind a busy process for the CPU (``bench/pty_latency.py`` measures it). With the
goals, the read requests and the replies on the tick's own thread, those milliseconds are the
tick's, and the loop misses its deadlines. :class:`BusWorker` wraps a bus (the Dynamixel
driver) and runs every transaction on one thread, in the order they were asked for (the
half-duplex line stays in order):

* :meth:`write_goals` checks the goals against the joint limits at once (a bad goal raises in
  the tick, nothing is sent) and queues the SyncWrite; a transmit failure is raised by the next
  :meth:`write_goals`, so it is counted one tick later, never lost. Goals still queued when
  newer ones come are not sent (counted: ``goals_superseded``): the servos get the newest;
* :meth:`request_feedback` / :meth:`request_health` queue the read, and the I/O thread sends it
  and waits for its replies (the driver's own bound, which the caller sets within a period so
  the thread is free for the next tick's); :meth:`collect_feedback` / :meth:`collect_health`
  take them, waiting at most ``collect_wait_s`` for replies still on their way, and otherwise
  fail that read with :class:`~companion.servo.faults.ServoReplyLate` (the next tick asks
  again; a read given up on is not sent if it has not been, ``reads_skipped``, and replies that
  come later are dropped, never taken for a newer read's). A read given up on that then fails
  on the line (the driver's timeout, a corrupt reply) is not lost: the next late collect raises
  that error instead, so a dead bus reads as failures, not as lateness;
* every other call (a blocking read, a reboot, torque) is queued too and waited for, with its
  error raised in the caller.

Waking the I/O thread lets it take the CPU from the tick: on a busy computer the tick may then
wait behind it and behind a busy process for a scheduler tick, with its work half done. The
leg loop therefore holds a tick's writes and requests (:meth:`hold`) and hands them over
together when the tick's work is done (:meth:`release`, at the end of its report); a blocking
call releases what is held first, so the line's order stays the tick's.

``stats`` holds the driver's counts and the I/O thread's: ``io_lag_ms`` (p50 / p99 / max of the
time from a write's queueing to its transmission over the last ``LAG_WINDOW`` writes: how late
goals reach the bus), ``late_collects`` (reads failed because the replies were not in).
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from companion.servo.faults import ServoPortError, ServoReplyLate
from foundation import rt

log = logging.getLogger(__name__)
LAG_WINDOW = 2000           # the writes the I/O lag percentiles are over (10 s at 200 Hz)
LAG_EVERY = 200             # writes between two computations of them
CALL_TIMEOUT_S = 2.0        # a queued blocking call not done by then fails (the thread is stuck)
_STOP = object()


class _Pending:
    """One split read on its way: the I/O thread fills it, the tick takes it once."""

    __slots__ = ("kind", "done", "value", "error", "abandoned")

    def __init__(self, kind: str):
        self.kind = kind
        self.done = threading.Event()
        self.value = None
        self.error: BaseException | None = None
        self.abandoned = False      # the tick gave up on it: not sent if not sent yet


class BusWorker:
    """``bus``'s transactions on an I/O thread (see the module doc).

    Args:
        bus: a :class:`~companion.servo.interfaces.ServoBus` with split reads (the driver, open).
        collect_wait_s: the longest a collect waits for a read's replies still on their way.
        clock: monotonic seconds (the lag figures).
    """

    def __init__(self, bus, *, collect_wait_s: float = 0.001, clock: Callable[[], float] = time.monotonic):
        if not 0.0 <= collect_wait_s <= 0.1:
            raise ValueError(f"collect_wait_s must be in 0..0.1 s, got {collect_wait_s!r}")
        self.bus, self.collect_wait_s, self._clock = bus, collect_wait_s, clock
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._pending: _Pending | None = None
        self._write_error: BaseException | None = None
        self._lags: collections.deque[float] = collections.deque(maxlen=LAG_WINDOW)
        self._late = 0
        self._writes, self._lag_at, self._lag_pct = 0, 0, None
        self._write_seq = 0         # the newest queued write; an older one still queued is not sent
        self._superseded = 0
        self._skipped_reads = 0
        self._missed_abandoned = 0
        self._abandoned_error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._holding = False
        self._held: list[Callable[[], None]] = []
        self._pause: Callable[[], None] | None = None

    # ---- the thread ------------------------------------------------------------------------

    def start(self, rt_priority: int | None = None) -> BusWorker:
        """Start the I/O thread (under SCHED_FIFO at ``rt_priority`` if given, like the loop's).

        Raises:
            RealTimeError: the OS refused the priority; nothing runs.
        """
        self._thread = rt.start_thread(self._run, "servo-io", rt_priority, "the servo bus's I/O thread")
        return self

    def set_pause(self, pause: Callable[[], None] | None) -> None:
        """Call ``pause()`` before each transaction and, in the driver, each time reply bytes
        come in (the leg loop's quiet window: the thread keeps out of the interpreter just before
        a tick); None: never."""
        self._pause = pause
        bus_pause = getattr(self.bus, "set_pause", None)
        if bus_pause is not None:
            bus_pause(pause)

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is _STOP:
                return
            if self._pause is not None:
                self._pause()
            try:
                job()
            except Exception as exc:            # noqa: BLE001 (a job's own errors are caught: a bug)
                with self._lock:
                    self._write_error = ServoPortError(f"the servo bus's I/O thread: {exc}")

    def close(self) -> None:
        """Finish what is queued, stop the thread, then close the bus (its shutdown policy)."""
        if self._thread is not None:
            self.release()
            self._jobs.put(_STOP)
            self._thread.join(CALL_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning("the servo bus's I/O thread is stuck in a transaction; closing the bus beside it")
            self._thread = None
        self.bus.close()

    def _call(self, fn: Callable[[], object]):
        """Run ``fn`` on the I/O thread after what is queued; its result or its error here."""
        if self._pending is not None:       # as the driver: another call drops a pending split read
            self._pending.abandoned = True
            self._pending = None
        if self._thread is None:
            return fn()                     # not started (start-up, tests): the caller's thread
        box = _Pending("call")

        def job():
            if not box.abandoned:           # the caller gave up: it must not happen behind its back
                try:
                    box.value = fn()
                except BaseException as exc:    # noqa: BLE001 (re-raised in the caller)
                    box.error = exc
            box.done.set()
        self.release()
        self._jobs.put(job)
        if not box.done.wait(CALL_TIMEOUT_S):
            box.abandoned = True
            raise ServoPortError(f"the servo bus's I/O thread did not answer in {CALL_TIMEOUT_S:g} s")
        if box.error is not None:
            raise box.error
        return box.value

    # ---- the tick's calls ------------------------------------------------------------------

    def hold(self, holding: bool = True) -> None:
        """From now on keep the tick's writes and read requests until the next :meth:`release`
        (the leg loop releases them at the end of each tick, see the module doc)."""
        self._holding = holding
        if not holding:
            self.release()

    def release(self) -> None:
        """Hand what is held to the I/O thread, in order."""
        held, self._held = self._held, []
        for job in held:
            self._jobs.put(job)

    def _submit(self, job: Callable[[], None]) -> None:
        if self._holding:
            self._held.append(job)
        else:
            self._jobs.put(job)

    def write_goals(self, legs_rad, grippers_rad) -> None:
        """Check the goals now (ValueError, ServoLimitError: nothing is sent) and queue the
        SyncWrite. Raises the previous write's transmit failure (ServoFault), if any."""
        ticks = self.bus.goals_to_ticks(legs_rad, grippers_rad)
        with self._lock:
            failed, self._write_error = self._write_error, None
        if self._thread is None:
            self.bus.write_ticks(ticks)
        else:
            queued = self._clock()
            self._write_seq += 1
            seq = self._write_seq

            def job():
                if seq != self._write_seq:      # newer goals are queued: send those
                    self._superseded += 1
                    return
                try:
                    self.bus.write_ticks(ticks)
                except Exception as exc:        # noqa: BLE001 (raised by the next write_goals)
                    with self._lock:
                        self._write_error = exc
                self._lags.append(self._clock() - queued)
                self._writes += 1
            self._submit(job)
        if failed is not None:
            raise failed

    def _request(self, kind: str, request: Callable[[], None], collect: Callable[[], object]) -> None:
        if self._pending is not None:
            raise ServoPortError(f"a {self._pending.kind} read is already pending: collect it first")
        if self._thread is None:
            request()
            self._pending = _Pending(kind)
            self._pending.value = collect
            return
        box = self._pending = _Pending(kind)

        def job():
            if box.abandoned:               # the tick that wanted it has given up: the line stays free
                self._skipped_reads += 1
                box.done.set()
                return
            missed = self.bus.stats.get("missed", 0)
            try:
                request()
                box.value = collect()
            except BaseException as exc:    # noqa: BLE001 (raised by the collect)
                box.error = exc
            if box.abandoned and self.bus.stats.get("missed", 0) > missed:
                self._missed_abandoned += 1     # already counted as a late collect
            if box.abandoned and box.error is not None:
                self._abandoned_error = box.error   # the line failed: said by the next late collect
            box.done.set()
        self._submit(job)

    def _collect(self, kind: str):
        box, self._pending = self._pending, None
        if box is None or box.kind != kind:
            raise ServoPortError(f"no {kind} read is pending" + (f" (a {box.kind} read is)" if box else ""))
        if self._thread is None:
            return box.value()
        if not box.done.wait(self.collect_wait_s):
            box.abandoned = True
            self._late += 1
            failed, self._abandoned_error = self._abandoned_error, None
            if failed is not None:          # an earlier read given up on failed on the line
                raise failed
            raise ServoReplyLate(None, f"{kind} replies not in {1e3 * self.collect_wait_s:g} ms after the tick "
                                       "asked for them (the I/O thread is still waiting for them)")
        self._abandoned_error = None        # this read's outcome is the line's news
        if box.error is not None:
            raise box.error
        return box.value

    def request_feedback(self, include_grippers: bool = True) -> None:
        self._request("positions", lambda: self.bus.request_feedback(include_grippers), self.bus.collect_feedback)

    def collect_feedback(self):
        return self._collect("positions")

    def request_health(self, servo_ids: list[int] | None = None) -> None:
        self._request("health", lambda: self.bus.request_health(servo_ids), self.bus.collect_health)

    def collect_health(self):
        return self._collect("health")

    # ---- everything else: queued and waited for --------------------------------------------

    def read_feedback(self, include_grippers: bool = True):
        return self._call(lambda: self.bus.read_feedback(include_grippers))

    def read_health(self, servo_ids: list[int] | None = None):
        return self._call(lambda: self.bus.read_health(servo_ids))

    def set_torque(self, enabled: bool) -> None:
        self._call(lambda: self.bus.set_torque(enabled))

    def reboot(self, servo_id: int) -> None:
        self._call(lambda: self.bus.reboot(servo_id))

    def torque_on(self, servo_id: int) -> None:
        self._call(lambda: self.bus.torque_on(servo_id))

    @property
    def stats(self) -> dict:
        """The driver's counts and the I/O thread's (the lag percentiles are recomputed once per
        ``LAG_EVERY`` writes: the leg loop reads this every tick)."""
        out = dict(self.bus.stats)
        if "missed" in out:
            out["missed"] -= self._missed_abandoned
        n = self._writes
        if self._lag_pct is None or n - self._lag_at >= LAG_EVERY:
            lags = np.array(self._lags) * 1e3
            self._lag_pct = ((float(np.percentile(lags, 50)), float(np.percentile(lags, 99)), float(lags.max()))
                             if len(lags) else None)
            self._lag_at = n
        if self._lag_pct is not None:
            out["io_lag_ms"] = self._lag_pct
        out["late_collects"] = self._late
        out["goals_superseded"] = self._superseded
        out["reads_skipped"] = self._skipped_reads
        return out

    @property
    def pending_read(self) -> str | None:
        """What a split read waits for ("positions", "health"), or None."""
        return None if self._pending is None else self._pending.kind

    def __getattr__(self, name: str):
        # the driver's other attributes (last_goals_ticks, ids, joints, ...) read through
        if name == "bus":
            raise AttributeError(name)
        return getattr(self.bus, name)
