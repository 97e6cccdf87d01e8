"""The leg loop in its own process (issue 17), end to end: ``morphogear sim`` and ``morphogear
companion`` as processes, a pymavlink script on the scripts endpoint, the FC stub's own stream on
a link of the test's own for what the robot does while the companion cannot say."""

from __future__ import annotations

import math
import os
import signal
import time

import pytest

from foundation import protocol as P
from foundation.protocol import MavResult
from tests.e2e.vehicle_harness import Vehicle, report

pytestmark = pytest.mark.timeout(240)


def _walking(v, since: float) -> None:
    v.link.wait_state(P.SupervisorState.WALKING, since, 20.0)
    time.sleep(1.5)                       # well into the gait


def test_the_leg_loop_process_killed_mid_walk_is_reported_and_started_again(tmp_path):
    with Vehicle(tmp_path) as v:
        (first,) = v.leg_loop_pids()
        assert first != v.companion.pid
        # a session of its own (its own autogroup; a Ctrl-C reaches the supervisor side only)
        assert os.getsid(first) == first != os.getsid(v.companion.pid)
        truth = v.fc_truth()
        try:
            t_walk = v.link.walk(1.0)
            _walking(v, t_walk)
            t_kill = time.monotonic()
            os.kill(first, signal.SIGKILL)
            t_fault, text = v.link.wait_text(r"servo fault: leg loop not responding", t_kill, 10.0)
            assert v.link.wait_ack(P.CMD_WALK, t_walk, 10.0)[1] in (MavResult.FAILED, MavResult.CANCELLED)
            t_back, _ = v.link.wait_text(r"servo fault cleared", t_fault, 60.0)
            pids = v.leg_loop_pids()
            assert len(pids) == 2 and pids[1] != first, pids
            assert os.getsid(pids[1]) == pids[1]
            # the legs held their last goals while no process drove them: the body did not fall
            held = truth.between(t_kill, t_back)
            assert held and max(max(abs(r), abs(p)) for *_, r, p in held) < math.radians(15)
            # the new process found the legs out of stance (killed mid-gait) and held them there
            # until the supervisor sent them back, reported and guarded as after a restart of
            # the whole companion; then the robot walks again
            v.link.wait_text(r"start-up: legs out of stance, returning from the measured pose", t_fault, 30.0)
            v.link.wait_text(r"safe stance reached after start-up", t_fault, 60.0)
            t2 = v.link.walk(0.21)
            assert v.link.wait_ack(P.CMD_WALK, t2, 60.0)[1] == MavResult.ACCEPTED
            report("leg loop killed", reported_after=t_fault - t_kill, back_after=t_back - t_kill)
        finally:
            truth.close()


def test_a_stalled_supervisor_side_sends_the_legs_to_stance(tmp_path):
    with Vehicle(tmp_path, truth=True) as v:
        t_walk = v.link.walk(2.0)
        _walking(v, t_walk)
        time.sleep(3.0)                                   # a whole trot cycle and more under way
        t_stop = time.monotonic()
        v.companion.send_signal(signal.SIGSTOP)          # router, component, supervisor: frozen
        try:
            time.sleep(5.0)
        finally:
            v.companion.send_signal(signal.SIGCONT)
        t_cont = time.monotonic()
        # the leg loop saw no heartbeat, stopped the walk and stood: by the end of the stall the body
        # is still, where it walked before it (the sim's own truth says so)
        # the trot moves the body in the second half of each 2.4 s cycle: over a whole cycle it walked
        walking, stood = v.truth.moved_m(t_stop - 3.5, t_stop), v.truth.moved_m(t_cont - 1.5, t_cont)
        assert walking > 0.05 and stood < 0.01, (walking, stood)
        _, text = v.link.wait_text(r"supervisor side silent", t_stop, 15.0)
        assert v.link.wait_ack(P.CMD_WALK, t_walk, 15.0)[1] in (MavResult.FAILED, MavResult.CANCELLED)
        v.link.wait_text(r"servo fault cleared", t_cont, 30.0)
        report("supervisor side stalled", walked_in_3_5_s=f"{100 * walking:.1f} cm",
               moved_at_the_end=f"{100 * stood:.2f} cm")
