"""foundation.rt's time slice at normal priority: asked, inherited, refused with the reason."""

from __future__ import annotations

import sys
import threading

import pytest

from foundation import rt


def _in_a_thread(fn):
    """Run fn in a fresh thread (a slice stays with the thread that asked) and return its result
    or raise its exception."""
    out: dict = {}

    def body():
        try:
            out["value"] = fn()
        except BaseException as exc:        # handed back to the test's thread
            out["error"] = exc

    t = threading.Thread(target=body)
    t.start()
    t.join(5.0)
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_a_slice_outside_what_the_kernel_accepts_is_refused_before_any_call():
    for bad in (50.0, 0.0, 200_000.0):
        with pytest.raises(rt.RealTimeError, match=r"outside 100-100000 us"):
            rt.set_slice(bad, "the test")


def test_a_slice_is_taken_by_the_thread_and_inherited_by_the_threads_it_starts():
    if _in_a_thread(rt._thread_slice_ns) is None:
        pytest.skip("this kernel shows no EEVDF slice in /proc (custom slices need Linux 6.12+)")

    def ask_then_start_one():
        before = rt._thread_slice_ns()
        rt.set_slice(250.0, "the test")
        child: list = []
        t = threading.Thread(target=lambda: child.append(rt._thread_slice_ns()))
        t.start()
        t.join(5.0)
        return before, rt._thread_slice_ns(), child[0]

    before, mine, child = _in_a_thread(ask_then_start_one)
    assert before != 250_000 and mine == 250_000 and child == 250_000
    assert _in_a_thread(rt._thread_slice_ns) == before          # other threads keep the default


def test_slice_refusal_asks_from_a_thread_of_its_own_and_gives_the_reason():
    assert rt.slice_refusal(50.0) == "time slice 50 us for a probe thread outside 100-100000 us"
    refused = rt.slice_refusal(100.0)
    if refused is not None:                 # an older kernel, or not Linux: the set_slice error
        assert "slice" in refused
        return
    assert rt._thread_slice_ns() != 100_000     # the caller's own slice is left as it was


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="thread names in /proc are Linux's")
def test_start_thread_names_the_thread_for_the_os_cut_to_15_bytes():
    seen: dict = {}
    done = threading.Event()

    def body():
        with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
            seen["comm"] = f.read().strip()
        done.set()

    rt.start_thread(body, "servo-io-a-very-long-name", None, "a test thread")
    assert done.wait(5.0)
    assert seen["comm"] == "servo-io-a-very"


@pytest.mark.skipif(sys.platform != "linux", reason="clock_nanosleep with TIMER_ABSTIME is Linux's")
def test_the_absolute_sleep_wakes_at_its_deadline_and_not_before():
    import time

    assert rt.absolute_sleep_until is not None                      # clock_nanosleep, TIMER_ABSTIME
    for _ in range(5):
        deadline = time.monotonic() + 0.003
        rt.absolute_sleep_until(deadline)
        assert time.monotonic() >= deadline
    before = time.monotonic()
    rt.absolute_sleep_until(before - 1.0)                            # already past: returns at once
    assert time.monotonic() - before < 0.05


def test_a_nice_the_os_refuses_is_a_typed_error_naming_the_privilege(monkeypatch):
    import errno
    import os

    def refuse(which, who, value):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    with pytest.raises(rt.RealTimeError, match=r"cannot run the vehicle at nice -5: .*CAP_SYS_NICE"):
        rt.set_nice(-5, "the vehicle")
    with pytest.raises(rt.RealTimeError, match="outside -20..19"):
        rt.set_nice(20, "the vehicle")
