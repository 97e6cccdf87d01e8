"""Real-time scheduling for a control thread: Linux SCHED_FIFO, asked for explicitly.

A 200 Hz loop in a Python process shares the CPU with everything else on the computer; under
load its wake-ups come late by whole milliseconds. Under SCHED_FIFO the thread runs as soon as
it is runnable, ahead of every normal process. It needs CAP_SYS_NICE: root, ``setcap
cap_sys_nice+ep`` on the interpreter, or an ``rtprio`` limit in /etc/security/limits.conf.
Linux's RT throttling (``kernel.sched_rt_runtime_us``, 95% by default) keeps a runaway thread
from locking the machine.

At normal priority there is a lighter lever: Linux 6.12's EEVDF scheduler lets a SCHED_OTHER
thread ask for a shorter time slice (``sched_setattr``'s ``sched_runtime``, 0.1-100 ms; the
default is the kernel's base slice, a few milliseconds). A thread with a short slice gets an
earlier virtual deadline when it wakes, so it preempts a busy process sooner; it gets no more
CPU than its fair share, and no privilege is needed. :func:`set_slice` asks for one for the
calling thread and the threads it starts later (they inherit it), or for a whole process.

A refused request is an error, never a silent fall-back: whoever asked for real time must know
they did not get it. :func:`slice_refusal` asks the kernel beforehand, for a caller that uses a
slice where the kernel takes one and says so where it does not.
"""

from __future__ import annotations

import ctypes
import os
import platform
import queue
import struct
import sys
import threading
import time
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


def set_nice(nice: int, what: str) -> None:
    """Run the whole process at ``nice`` (-20..19): on Linux the nice value is per thread and
    a new thread takes its creator's, so every thread there is now (the calling one, and those
    a library started at import, such as a BLAS pool) gets it, and every thread started after.

    Raises:
        RealTimeError: out of range, or refused by the OS (a lower nice than now needs
            CAP_SYS_NICE or an RLIMIT_NICE that allows it).
    """
    if not -20 <= nice <= 19:
        raise RealTimeError(f"nice {nice} outside -20..19")
    try:
        tids = _process_threads()
    except OSError:
        tids = [0]                  # no /proc: the calling thread (the process, elsewhere)
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except ProcessLookupError:
            pass                    # a thread that has just ended
        except OSError as exc:
            raise RealTimeError(f"cannot run {what} at nice {nice}: {exc.strerror} (a lower nice "
                                "needs CAP_SYS_NICE or an RLIMIT_NICE that allows it)") from None


def _process_threads() -> list[int]:
    """The OS ids of every thread this process has now (Linux: /proc/self/task; OSError elsewhere)."""
    return sorted(int(t) for t in os.listdir("/proc/self/task"))


SLICE_MIN_US, SLICE_MAX_US = 100.0, 100_000.0        # what the kernel accepts for a fair thread
_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "armv7l": 380, "armv6l": 380}   # syscall numbers


def _thread_slice_ns(tid: int | None = None) -> int | None:
    """A thread's EEVDF slice (``se.slice`` in /proc; this thread's by default), or None where
    the kernel shows none."""
    tid = threading.get_native_id() if tid is None else tid
    try:
        with open(f"/proc/self/task/{tid}/sched") as f:
            for line in f:
                if line.startswith("se.slice"):
                    return int(line.split(":")[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def set_slice(slice_us: float, what: str, whole_process: bool = False) -> None:
    """Give the calling thread (and the threads it starts later) a custom EEVDF time slice of
    ``slice_us`` microseconds at normal priority (module doc); with ``whole_process`` every
    thread the process has now too (a library's worker threads started at import). Nice
    values are kept.

    Raises:
        RealTimeError: the slice is outside 100-100,000 us, the OS is not Linux on a known
            architecture, the call failed, or the kernel ignored it (before Linux 6.12 a fair
            thread's ``sched_runtime`` is not used: checked in /proc).
    """
    if not SLICE_MIN_US <= slice_us <= SLICE_MAX_US:
        raise RealTimeError(f"time slice {slice_us:g} us for {what} outside {SLICE_MIN_US:g}-{SLICE_MAX_US:g} us")
    nr = _SCHED_SETATTR.get(platform.machine())
    if not sys.platform.startswith("linux") or nr is None:
        raise RealTimeError(f"cannot give {what} a time slice: sched_setattr is known here only on Linux "
                            f"({', '.join(_SCHED_SETATTR)}), not {sys.platform} {platform.machine()}")
    libc = ctypes.CDLL(None, use_errno=True)
    me = threading.get_native_id()
    tids = _process_threads() if whole_process else [me]
    for tid in tids:
        nice = os.getpriority(os.PRIO_PROCESS, tid)
        # struct sched_attr (version 0, 48 bytes): size, policy (SCHED_OTHER), flags, nice,
        # priority, runtime (the slice, ns), deadline, period
        attr = ctypes.create_string_buffer(struct.pack("=IIQiIQQQ", 48, 0, 0, nice, 0, int(slice_us * 1000), 0, 0))
        if libc.syscall(nr, 0 if tid == me else tid, attr, 0) != 0:
            err = ctypes.get_errno()
            raise RealTimeError(f"cannot give {what} a {slice_us:g} us time slice: {os.strerror(err)}")
    got = _thread_slice_ns()
    if got is None or abs(got - slice_us * 1000) > 1000:
        raise RealTimeError(f"the kernel ignored the {slice_us:g} us time slice for {what} (se.slice "
                            f"{got} ns; custom slices need Linux 6.12 or later)")


def slice_refusal(slice_us: float) -> str | None:
    """None if this kernel gives a thread a ``slice_us`` time slice, else why not (the
    :class:`RealTimeError`'s text). Asked from a short-lived thread: this one's slice stays."""
    result: list[str | None] = []

    def probe() -> None:
        try:
            set_slice(slice_us, "a probe thread")
            result.append(None)
        except RealTimeError as exc:
            result.append(str(exc))
    t = threading.Thread(target=probe, name="slice-probe")
    t.start()
    t.join()
    return result[0]


_PR_SET_NAME = 15
_OS_NAME_MAX = 15           # bytes of a Linux thread name (TASK_COMM_LEN 16, with the NUL)


def name_os_thread(name: str) -> bool:
    """Give the calling thread ``name`` (its first 15 bytes) where the OS shows it: ``top -H``,
    ``ps -L``, ``perf sched``, /proc/PID/task/TID/comm. Python 3.11 names its threads only for
    itself. True if the OS took the name; False off Linux or if prctl refused (the name is a
    help for whoever watches the process, never needed to run)."""
    if sys.platform != "linux":
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        raw = name.encode("utf-8", "replace")[:_OS_NAME_MAX]
        return libc.prctl(_PR_SET_NAME, ctypes.c_char_p(raw), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_EINTR = 4


def _absolute_sleeper() -> Callable[[float], None] | None:
    """libc's clock_nanosleep on CLOCK_MONOTONIC with TIMER_ABSTIME, as ``f(deadline_s)``, or
    None where there is none (not Linux, or ``time.monotonic`` reads another clock)."""
    if sys.platform != "linux" or "CLOCK_MONOTONIC)" not in time.get_clock_info("monotonic").implementation:
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p)
    fn.restype = ctypes.c_int

    def sleep_until(deadline_s: float) -> None:
        sec = int(deadline_s // 1)
        ts = _Timespec(sec, min(999_999_999, int((deadline_s - sec) * 1e9)))
        # ctypes releases the interpreter lock for the call; EINTR (a signal) sleeps on
        while fn(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == _EINTR:
            pass

    return sleep_until


# ``absolute_sleep_until(t)`` sleeps until ``time.monotonic()`` reaches ``t`` and returns at once
# if it has; None where the OS has no absolute sleep (a caller then sleeps what is left, read
# just before the sleep). The wake-up time is absolute, so whatever delays the caller between
# reading the clock and going to sleep (waiting for the interpreter lock that another thread
# took at a switch, or for a core) does not move it; a relative sleep computed before such a
# delay wakes that much late.
absolute_sleep_until: Callable[[float], None] | None = _absolute_sleeper()


def start_thread(target: Callable[[], None], name: str, priority: int | None,
                 what: str) -> threading.Thread:
    """Start a daemon thread named ``name`` (for the OS too: :func:`name_os_thread`) running
    ``target``, first under SCHED_FIFO ``priority`` if given.

    Returns once the thread has its priority (or runs without one).

    Raises:
        RealTimeError: the priority was refused; ``target`` never ran.
    """
    if priority is not None:
        check_priority(priority)
    outcome: queue.SimpleQueue = queue.SimpleQueue()

    def body() -> None:
        name_os_thread(name)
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
