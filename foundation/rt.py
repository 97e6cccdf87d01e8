"""Real-time scheduling for a control thread: Linux SCHED_FIFO, asked for explicitly.

A 200 Hz loop in a Python process shares the CPU with everything else on the computer; under
load its wake-ups come late by whole milliseconds. Under SCHED_FIFO the thread runs as soon as
it is runnable, ahead of every normal process. It needs CAP_SYS_NICE: root, ``setcap
cap_sys_nice+ep`` on the interpreter, or an ``rtprio`` limit in /etc/security/limits.conf.
Linux's RT throttling (``kernel.sched_rt_runtime_us``, 95% by default) keeps a runaway thread
from locking the machine.

A refused request is an error, never a silent fall-back: whoever asked for real time must know
they did not get it.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable

from foundation.errors import MorphoGearError


class RealTimeError(MorphoGearError):
    """The priority is out of range, or the OS refused SCHED_FIFO."""


def check_priority(priority: int) -> None:
    """Raises RealTimeError if ``priority`` is outside SCHED_FIFO's range (1..99 on Linux)."""
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise RealTimeError(f"real-time priority {priority} outside SCHED_FIFO's {lo}..{hi}")


def make_this_thread_fifo(priority: int, what: str) -> None:
    """Put the calling thread (only it: on Linux the policy is per thread) under SCHED_FIFO.

    Raises:
        RealTimeError: out of range, or refused by the OS (the reason names the privilege).
    """
    check_priority(priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise RealTimeError(f"cannot run {what} at SCHED_FIFO priority {priority}: {exc.strerror} "
                            "(needs CAP_SYS_NICE or an rtprio limit)") from None


def start_thread(target: Callable[[], None], name: str, priority: int | None,
                 what: str) -> threading.Thread:
    """Start a daemon thread running ``target``, first under SCHED_FIFO ``priority`` if given.

    Returns once the thread has its priority (or runs without one).

    Raises:
        RealTimeError: the priority was refused; ``target`` never ran.
    """
    if priority is not None:
        check_priority(priority)
    outcome: queue.SimpleQueue = queue.SimpleQueue()

    def body() -> None:
        if priority is not None:
            try:
                make_this_thread_fifo(priority, what)
            except RealTimeError as exc:
                outcome.put(exc)
                return
        outcome.put(None)
        target()

    t = threading.Thread(target=body, name=name, daemon=True)
    t.start()
    refused = outcome.get(timeout=5.0)
    if refused is not None:
        t.join(1.0)
        raise refused
    return t
