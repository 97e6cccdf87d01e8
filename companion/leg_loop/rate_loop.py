"""The fixed-rate loop the leg control runs in, and the counts it keeps.

:class:`FixedRateLoop` calls a tick at a fixed rate with one absolute deadline per tick (one sleep
to the next deadline, never a chain of relative sleeps, so lateness does not accumulate). It
records each tick's start lateness and duration in :class:`LoopStats` and counts deadline
misses; a tick that falls more than a period behind skips ahead instead of bursting. With
``spin_s`` it wakes that early and spins to the deadline, so the OS wake-up and the wait for
the interpreter lock fall inside the margin. With a real-time priority its thread runs under
Linux SCHED_FIFO (:mod:`foundation.rt`).

A tick that raises is a bug, not a reason to stop the legs' loop: it is logged and reported
(``on_error``), the loop goes on.
"""

from __future__ import annotations

import logging
import threading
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


class FixedRateLoop:
    """Run ``tick`` every ``period_s`` (see the module doc).

    Args:
        tick: one control cycle.
        period_s: the period.
        stats: where lateness, durations and misses go.
        clock, sleep: monotonic seconds and a sleep.
        on_error: ``on_error(text)``: a tick raised.
        name: the thread's name.
    """

    def __init__(self, tick: Callable[[], None], period_s: float, stats: LoopStats, *,
                 clock: Callable[[], float], sleep: Callable[[float], None],
                 on_error: Callable[[str], None], name: str = "body-200Hz"):
        self.tick, self.period_s, self.stats = tick, period_s, stats
        self.clock, self.sleep, self.on_error, self.name = clock, sleep, on_error, name
        self.spin_s = 0.0           # wake this early and spin to the deadline (0: just sleep)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def run(self) -> None:
        """Tick until :meth:`stop`, one absolute deadline per tick (this thread)."""
        deadline = self.clock()
        while not self._stop.is_set():
            start = self.clock()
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
            if self.spin_s > 0.0 and deadline - now > self.spin_s:
                self.sleep(deadline - now - self.spin_s)
                while self.clock() < deadline:
                    pass
            else:
                self.sleep(deadline - now)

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
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
