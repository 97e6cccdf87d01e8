"""The fixed-rate loop the leg control runs in, and the counts it keeps.

:class:`FixedRateLoop` calls a tick at a fixed rate with one absolute deadline per tick (one sleep
to the next deadline, never a chain of relative sleeps, so lateness does not accumulate). Given
``sleep_until`` (in real time, :func:`foundation.rt.absolute_sleep_until`) the sleep itself is to that
absolute time, so a delay between the end of a tick and the sleep (the interpreter lock handed
to a thread the tick woke, which then waits for a core) does not move the wake-up. It
records each tick's start lateness and duration in :class:`LoopStats` and counts deadline
misses; a tick that falls more than a period behind skips ahead instead of bursting. With
``spin_s`` it wakes that early and spins to the deadline, so the OS wake-up and the wait for
the interpreter lock fall inside the margin. With a real-time priority its thread runs under
Linux SCHED_FIFO (:mod:`foundation.rt`).

:class:`QuietWindow` keeps the threads that share the loop's interpreter (the servo bus's I/O
thread, the channel's reader and sender) out of the last ``quiet_s`` before each deadline: a
thread that wakes then waits until the tick has started before it runs Python code. A tick
that wakes while another thread holds the interpreter lock waits for that thread, and on a
busy computer that thread may itself be waiting for a core, behind a busy process, for up to a
scheduler tick (4 ms at the kernel's 250 Hz): the window makes it likely that nobody holds the
lock when the deadline comes.

A tick that raises is a bug, not a reason to stop the legs' loop: it is logged and reported
(``on_error``), the loop goes on.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from foundation import rt

log = logging.getLogger(__name__)

KEEP_SAMPLES = 200_000          # per-tick samples kept (the older half dropped beyond this)


@dataclass
class LoopStats:
    ticks: int = 0
    deadline_misses: int = 0
    servo_errors: int = 0
    trims: int = 0                  # body trims applied (request_trim), at the bounds, refused
    trims_saturated: int = 0
    trims_refused: int = 0
    corrections: int = 0            # per-cycle corrections handed to the engine (request_correction), refused
    corrections_refused: int = 0
    lateness_s: list[float] = field(default_factory=list)   # tick start minus its deadline
    duration_s: list[float] = field(default_factory=list)   # how long each tick took (run() only)

    def summary(self) -> dict:
        late = np.array(self.lateness_s) if self.lateness_s else np.zeros(1)
        return {"ticks": self.ticks, "deadline_misses": self.deadline_misses,
                "servo_errors": self.servo_errors,
                "trims": self.trims, "trims_saturated": self.trims_saturated, "trims_refused": self.trims_refused,
                "corrections": self.corrections, "corrections_refused": self.corrections_refused,
                "lateness_p50_ms": float(np.percentile(late, 50) * 1e3),
                "lateness_p99_ms": float(np.percentile(late, 99) * 1e3),
                "lateness_max_ms": float(late.max() * 1e3)}


def _keep(samples: list[float], value: float) -> None:
    samples.append(value)
    if len(samples) > KEEP_SAMPLES:
        del samples[:KEEP_SAMPLES // 2]


class QuietWindow:
    """The last ``quiet_s`` before each of the loop's deadlines, kept free of other threads'
    Python work (module doc). The loop calls :meth:`arm` with its next deadline after a tick and
    :meth:`opened` when a tick starts; the other threads call :meth:`wait_out` where they wake.

    Args:
        quiet_s: the window (0: none; at most a period).
        clock: the loop's clock.
    """

    def __init__(self, quiet_s: float = 0.0, clock: Callable[[], float] | None = None):
        self.quiet_s = float(quiet_s)
        self.clock = clock or time.monotonic
        self._start_by = math.inf   # the window's end: the next deadline (inf: a tick runs, no wait)
        self._started = threading.Event()
        self._started.set()
        self.waits = 0              # times a thread waited for a tick to start

    def arm(self, deadline: float) -> None:
        """The loop's next tick is due at ``deadline`` (the loop's thread, after a tick)."""
        self._started.clear()
        self._start_by = deadline

    def opened(self) -> None:
        """A tick has started: whoever waits goes on (the loop's thread)."""
        self._start_by = math.inf
        self._started.set()

    def wait_out(self) -> None:
        """If the next tick is due within the window, wait until it starts, and at most the
        window and a millisecond past its deadline (a stalled loop does not stall the caller)."""
        if self.quiet_s <= 0.0:
            return
        left = self._start_by - self.clock()
        if not -self.quiet_s <= left <= self.quiet_s:
            return                  # not in the window (or a tick runs), or the tick is far behind
        self.waits += 1
        self._started.wait(max(0.0, left) + 0.001)


class FixedRateLoop:
    """Run ``tick`` every ``period_s`` (see the module doc).

    Args:
        tick: one control cycle.
        period_s: the period.
        stats: where lateness, durations and misses go.
        clock, sleep: monotonic seconds and a sleep.
        sleep_until: ``sleep_until(t)`` sleeps until ``clock()`` reaches ``t`` (None: ``sleep``
            of what is left, read just before it).
        on_error: ``on_error(text)``: a tick raised.
        name: the thread's name.
    """

    def __init__(self, tick: Callable[[], None], period_s: float, stats: LoopStats, *,
                 clock: Callable[[], float], sleep: Callable[[float], None],
                 on_error: Callable[[str], None], name: str = "body-200Hz",
                 sleep_until: Callable[[float], None] | None = None):
        self.tick, self.period_s, self.stats = tick, period_s, stats
        self.clock, self.sleep, self.on_error, self.name = clock, sleep, on_error, name
        self.sleep_until = sleep_until or self._sleep_left
        self.spin_s = 0.0           # wake this early and spin to the deadline (0: just sleep)
        self.quiet = QuietWindow(0.0, clock)    # other threads keep out of the last part of each sleep
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def run(self) -> None:
        """Tick until :meth:`stop`, one absolute deadline per tick (this thread)."""
        try:
            self._ticks()
        finally:
            self.quiet.opened()

    def _ticks(self) -> None:
        quiet = self.quiet
        deadline = self.clock()
        while not self._stop.is_set():
            start = self.clock()
            quiet.opened()
            _keep(self.stats.lateness_s, start - deadline)
            try:
                self.tick()
            except Exception as exc:   # a bug must not kill the loop: report, keep the goals
                log.exception("control tick failed")
                self.on_error(f"control loop error: {exc}")
            deadline += self.period_s
            now = self.clock()
            _keep(self.stats.duration_s, now - start)
            if now > deadline:
                self.stats.deadline_misses += 1
                if now - deadline > self.period_s:       # far behind: skip, don't burst
                    deadline = now
                continue
            quiet.arm(deadline)
            if self.spin_s > 0.0 and deadline - now > self.spin_s:
                self.sleep_until(deadline - self.spin_s)
                while self.clock() < deadline:
                    pass
            else:
                self.sleep_until(deadline)

    def _sleep_left(self, until: float) -> None:
        left = until - self.clock()
        if left > 0.0:
            self.sleep(left)

    def start(self, rt_priority: int | None = None, what: str = "the 200 Hz control loop") -> None:
        """Run in a thread of its own, under SCHED_FIFO at ``rt_priority`` if given.

        Raises:
            RealTimeError: the priority is out of range or the OS refused it; nothing runs.
        """
        self._stop.clear()
        self._thread = None
        self._thread = rt.start_thread(self.run, self.name, rt_priority, what)

    @property
    def thread(self) -> threading.Thread | None:
        return self._thread

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self.quiet.opened()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
