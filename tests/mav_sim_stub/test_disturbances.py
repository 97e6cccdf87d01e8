"""``mav_sim_stub.disturbances``: the CPU hogs the benches load the computer with."""

from mav_sim_stub.disturbances import CpuHogs


def test_cpu_hogs_run_until_stopped_and_are_reaped():
    with CpuHogs(2) as hogs:
        procs = list(hogs.procs)
        assert len(procs) == 2 and all(p.poll() is None for p in procs)   # busy, not exited
    assert hogs.procs == [] and all(p.returncode is not None for p in procs)
    hogs.stop()                                                          # again: nothing to do


def test_cpu_hogs_default_to_one_per_core_and_zero_is_none():
    import os

    assert CpuHogs().n == (os.cpu_count() or 2)
    with CpuHogs(0) as hogs:
        assert hogs.procs == []
