"""bench/loop_sched.py's reading of a scheduler trace: which thread lost the CPU, to whom, for
how long (a made-up trace of a few lines, in perf's own formats)."""

import importlib.util

from tests import REPO

_spec = importlib.util.spec_from_file_location("loop_sched", REPO / "bench" / "loop_sched.py")
loop_sched = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(loop_sched)

# perf sched timehist --state: time [cpu] task[tid/pid] wait sch-delay run state
TIMEHIST = """\
           time    cpu  task name                       wait time  sch delay   run time
                        [tid/pid]                          (msec)     (msec)     (msec)
--------------- ------  ------------------------------  ---------  ---------  ---------
     100.000000 [0000]  cpu-hog[900]                        0.000      0.000      1.000      R
     100.001000 [0000]  body-200Hz[11/10]                   4.000      0.010      0.300      R
     100.003500 [0000]  cpu-hog[900]                        0.000      0.000      2.500      R
     100.004000 [0000]  body-200Hz[11/10]                   2.500      0.000      0.500      S
     100.006000 [0001]  servo-io[12/10]                     1.000      0.020      0.100      S
     100.009000 [0000]  body-200Hz[11/10]                   4.500      0.700      0.200      S
     100.010000 [0001]  dxl-emulator /d[50/40]              0.000      0.000      0.100      S
     100.020000 [0000]  cpu-hog[900]                        0.000      0.000      1.000      R
"""
SCRIPT = """\
      python    11 [000]   100.001000: sched:sched_switch: prev_comm=body-200Hz prev_pid=11 prev_prio=120 prev_state=R ==> next_comm=cpu-hog next_pid=900 next_prio=120
"""


def test_a_preemption_is_counted_with_its_wait_and_who_took_the_cpu():
    rows = loop_sched.parse_timehist(TIMEHIST)
    assert len(rows) == 8 and rows[6][2] == "dxl-emulator /d"      # a name with a space
    window = loop_sched.hog_window(rows)
    assert window == (100.0, 100.02)
    switches = [(100.001, 11, "R", "cpu-hog", 900)]
    assert loop_sched._SWITCH.search(SCRIPT.splitlines()[0]).group(4) == "cpu-hog"
    result = loop_sched.analyse(rows, switches, window)
    assert result["pid"] == 10
    tick = result["threads"]["body-200Hz[11]"]
    assert tick["preempted_wait_ms"] == [2.5]          # lost the CPU at 100.001, back 2.5 ms later
    assert tick["preempted_over_1ms"] == 1
    assert tick["taken_by"] == {"cpu-hog": 1} and tick["taken_long_by"] == {"cpu-hog": 1}
    assert tick["wake_delay_ms"] == [0.7]              # slept (S) at 100.004, ran 0.7 ms after its wake-up
    assert abs(tick["cpu_ms_per_tick"] - 1.0 / 4.0) < 1e-9     # 1.0 ms of CPU over 4 ticks (20 ms)
    assert "servo-io[12]" in result["threads"] and "dxl-emulator /d[50]" not in result["threads"]
    assert "body-200Hz[11]" in loop_sched.report(result, 0.02)
