"""Fault drills, end to end: real processes (``morphogear sim`` + ``morphogear companion``), real
sockets, the servo bus on a pty, in real time. Each drill injects a fault at run time the way
ArduPilot SITL does -- a SIM_* parameter set with PARAM_SET through the companion's router --
and asserts the safe state the robot must reach, prints the time it took to get there
(``[drill] ...`` lines, shown with ``pytest -s``), and checks that the companion's session tlog
and the sim's log record it.

Time bounds are generous (a loaded 2-core machine runs these); they only say "reached the safe
state", the printed figures are the measurement.

The fifth drill of issue 9, a corrupt or incompatible params file at start, is covered with
real processes by ``tests/companion/test_startup_errors.py``: one line naming the file and the
key, exit code 2, and nothing opened or moved (the servo pty gets no byte, the FC no connection).
"""

from __future__ import annotations

import re
import time

import pytest

from foundation import protocol as P
from foundation.params import load_robot
from foundation.protocol import MavResult
from foundation.protocol import SupervisorState as S
from tests.e2e.vehicle_harness import (
    COPTER_GUIDED,
    COPTER_LAND,
    MAV_CMD_ARM,
    MAV_CMD_TAKEOFF,
    Vehicle,
    report,
)

pytestmark = pytest.mark.timeout(240)

SAFE_S = 20.0          # fault injected -> safe stance reached (measured: a few seconds)


def _servo(leg: int, joint: str) -> int:
    robot = load_robot()
    return robot.servo(robot.leg_names[leg], joint).id


def _walking(v: Vehicle, distance_m: float = 2.0, gait: int = 0) -> float:
    """Start a walk and return once the gait is well under way."""
    link = v.link
    t = link.walk(distance_m, 0, gait)
    link.wait_ack(P.CMD_WALK, t, 10.0, final=False)
    link.wait_state(S.WALKING, t, 10.0)
    link.wait(lambda: link.seen.values.get(P.NV_WALKED, (0, 0))[1] > 0.05, 30.0, "the body walking")
    return t


def _stands(v: Vehicle, since: float, timeout_s: float = 15.0, tol_m: float = 0.04) -> float:
    """Wait until the FC's physics shows the body back at standing height and level."""
    link = v.link
    link.wait(lambda: link.seen.positions and link.seen.positions[-1][0] > since
              and link.body_level_and_still(v.standing_down_m, tol_m=tol_m, tilt_deg=6.0),
              timeout_s, "the body standing level at its standing height")
    return time.monotonic()


def _walk_refused(v: Vehicle, reason: str) -> str:
    link = v.link
    t = link.walk(0.2)
    _, result = link.wait_ack(P.CMD_WALK, t, 10.0)
    assert result == MavResult.DENIED
    _, text = link.wait_text(r"WALK DENIED: " + reason, t, 10.0)
    return text


def test_servo_stops_answering_mid_gait_safe_stance_refusal_and_recovery(tmp_path):
    sid = _servo(1, "knee")                      # right hind knee
    with Vehicle(tmp_path) as v:
        link = v.link
        walk_t = _walking(v)
        t0, value = link.set_param("SIM_SRV_FAIL_ID", sid)
        assert value == sid
        t_fault, text = link.wait_text(rf"servo fault: .*servo {sid}\b", t0, SAFE_S)
        assert "timeout" in text
        _, result = link.wait_ack(P.CMD_WALK, walk_t, SAFE_S)
        assert result == MavResult.FAILED                  # the walk ended, it did not complete
        t_safe, _ = link.wait_text(r"^safe stance reached$", t0, SAFE_S)
        link.wait_state(S.ON_GROUND, t0, 5.0)
        assert int(link.seen.values[P.NV_FAULTS][1]) & P.Faults.SERVO_FAULT
        t_stand = _stands(v, t_safe)
        refused = _walk_refused(v, "walk refused: servo fault")
        # the servo answers again: the fault clears and the robot walks
        t1, _ = link.set_param("SIM_SRV_FAIL_ID", 0)
        t_clear, _ = link.wait_text(r"^servo fault cleared$", t1, 15.0)
        t = link.walk(0.25)     # not 0.2 m again: within 1.6 s that is a retry of the refused one
        _, result = link.wait_ack(P.CMD_WALK, t, 40.0)
        assert result == MavResult.ACCEPTED, link.companion_texts(t)
        report("servo silent mid-gait", servo=sid, detected=t_fault - t0, safe_stance=t_safe - t0,
               body_standing=t_stand - t0, cleared_after_recovery=t_clear - t1)
    tlog = v.tlog_texts()          # after the companion closed it
    assert any(re.search(rf"servo fault: .*servo {sid}\b.*safe stance", x) for x in tlog), \
        [x for x in tlog if "servo" in x]        # which fault texts the tlog holds, if not this one
    assert "safe stance reached" in tlog and refused in tlog and "servo fault cleared" in tlog
    assert f"fault injection: servo {sid} stops answering" in v.sim_log()


@pytest.mark.parametrize("fault,bits,leg,joint", [("overheating", 4, 3, "hip_pitch"),
                                                  ("overload", 32, 0, "knee")])
def test_servo_hardware_error_mid_gait_is_named_and_the_robot_stands(tmp_path, fault, bits, leg, joint):
    sid = _servo(leg, joint)
    with Vehicle(tmp_path) as v:
        link = v.link
        walk_t = _walking(v)
        link.set_param("SIM_SRV_HWERR", bits)         # nothing yet: no servo named
        t0, value = link.set_param("SIM_SRV_HWERR_ID", sid)
        assert value == sid
        t_fault, text = link.wait_text(rf"servo fault: .*servo {sid}\b.*{fault}", t0, SAFE_S)
        _, result = link.wait_ack(P.CMD_WALK, walk_t, SAFE_S)
        assert result == MavResult.FAILED
        t_safe, _ = link.wait_text(r"^safe stance reached$", t0, SAFE_S)
        link.wait_state(S.ON_GROUND, t0, 5.0)
        t_stand = _stands(v, t_safe)
        _walk_refused(v, "walk refused: servo fault")
        t = link.command(MAV_CMD_ARM, 1, target=(1, 1))
        _, result = link.wait_ack(MAV_CMD_ARM, t, 10.0, comp=1)
        assert result == MavResult.DENIED and not link.seen.fc_armed
        link.wait_text(r"ARM DENIED: arm refused: servo fault", t, 10.0)
        # a bad value is refused as usual and changes nothing
        _, value = link.set_param("SIM_SRV_HWERR_ID", 99)
        assert value == sid
        link.wait_text(r"no servo 99 on the bus", t, 10.0, comp=1)
        report(f"servo {fault} mid-gait", servo=sid, detected=t_fault - t0, safe_stance=t_safe - t0,
               body_standing=t_stand - t0)
    tlog = v.tlog_texts()          # after the companion closed it
    assert any(re.search(rf"servo fault: .*servo {sid}\b.*{fault}.*safe stance", x) for x in tlog), tlog
    assert "safe stance reached" in tlog
    assert f"fault injection: servo {sid} hardware error 0x{bits:02X} ({fault})" in v.sim_log()


def _bus_counters(sim_log: str) -> dict[str, int]:
    m = re.findall(r"servo bus: instructions (\d+), corrupt instructions (\d+), replies (\d+), "
                   r"noise bytes in/out (\d+)/(\d+), goal jumps (\d+) \(largest goal step ([\d.]+) rad\)", sim_log)
    assert m, "no servo bus counters in the sim log"
    last = m[-1]
    return {"instructions": int(last[0]), "corrupt": int(last[1]), "noise_in": int(last[3]),
            "noise_out": int(last[4]), "goal_jumps": int(last[5]), "largest_step_rad": float(last[6])}


def test_bus_noise_walk_goes_on_at_1e_3_and_stops_safely_at_3e_2(tmp_path):
    with Vehicle(tmp_path) as v:
        link = v.link
        t0, value = link.set_param("SIM_SRV_NOISE", 1e-3)
        assert value == pytest.approx(1e-3)
        t = link.walk(0.5)
        _, result = link.wait_ack(P.CMD_WALK, t, 60.0)
        assert result == MavResult.ACCEPTED, link.companion_texts(t)    # the walk went on
        assert not any("servo fault" in x for x in link.companion_texts(t0))
        low_done = time.monotonic()
        # a rate no bus survives: the companion must stop safely, with a reason
        walk_t = _walking(v, 2.0)
        t1, _ = link.set_param("SIM_SRV_NOISE", 3e-2)
        t_fault, text = link.wait_text(r"servo fault: .*(timeout|crc)", t1, SAFE_S)
        _, result = link.wait_ack(P.CMD_WALK, walk_t, SAFE_S)
        assert result == MavResult.FAILED
        t_safe, _ = link.wait_text(r"^safe stance reached$", t1, SAFE_S)
        t_stand = _stands(v, t_safe)
        _walk_refused(v, "walk refused: servo fault")
        t2, _ = link.set_param("SIM_SRV_NOISE", 0)
        link.wait_text(r"^servo fault cleared$", t2, 15.0)
        time.sleep(2.5)                                 # one more bus report from the sim
        report("bus noise", walk_at_1e_3=f"completed in {low_done - t:.1f} s", fault_at_3e_2=text[:60],
               detected=t_fault - t1, safe_stance=t_safe - t1, body_standing=t_stand - t1)
    bus = _bus_counters(v.sim_log())
    loop = re.findall(r"loop: ticks (\d+), deadline misses (\d+), servo errors (\d+), bus retries (\d+), "
                      r".*bus reads missed (\d+)", v.companion_log())
    assert loop, "no loop report in the companion log"
    ticks, misses, errors, retries, missed = map(int, loop[-1])
    print(f"[drill] bus noise counters: sim {bus}; companion ticks {ticks}, deadline misses {misses}, "
          f"servo errors {errors}, bus retries {retries}, split reads missed {missed}")
    assert bus["noise_in"] > 0 and bus["noise_out"] > 0 and bus["corrupt"] > 0   # the noise was real
    # and the companion saw it: a corrupt split read is missed (asked again at the next tick,
    # not read again inside this one), an acknowledged write or a blocking read is retried
    assert errors > 0 and missed > 0
    assert bus["goal_jumps"] == 0                        # no servo moved because of garbage


def _fly_to(v: Vehicle, alt_m: float) -> None:
    link = v.link
    link.wait(lambda: link.seen.battery_v > 0, 10.0, "BATTERY_STATUS")
    link.set_mode(COPTER_GUIDED)
    for _ in range(20):             # the FC's prearm checks need a few seconds after boot
        t = link.command(MAV_CMD_ARM, 1, target=(1, 1))
        _, result = link.wait_ack(MAV_CMD_ARM, t, 10.0, comp=1)
        if result == MavResult.ACCEPTED:
            break
        time.sleep(1.0)
    assert link.wait(lambda: link.seen.fc_armed, 10.0, "FC armed")
    t = link.command(MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, target=(1, 1))
    _, result = link.wait_ack(MAV_CMD_TAKEOFF, t, 10.0, comp=1)
    assert result == MavResult.ACCEPTED
    link.wait(lambda: link.seen.position_ned[2] < v.standing_down_m - (alt_m - 0.4), 40.0, f"{alt_m} m up")


def test_battery_failsafe_in_flight_lands_legs_in_landing_pose_then_refuses_takeoff(tmp_path):
    with Vehicle(tmp_path) as v:
        link = v.link
        assert link.set_param("BATT_FS_LOW_ACT", 1)[1] == 1          # ArduPilot's low action: land
        assert link.set_param("BATT_LOW_TIMER", 2)[1] == 2
        _fly_to(v, 3.0)
        link.wait_state(S.IN_FLIGHT, 0.0, 10.0)
        t0, value = link.set_param("SIM_BATT_VOLTAGE", 21.3)   # sags to ~20.8 V at hover: < BATT_LOW_VOLT 21
        assert value == pytest.approx(21.3)
        t_fs, _ = link.wait_text(r"Battery 1 is low", t0, 20.0, comp=1)
        link.wait(lambda: link.seen.fc_mode == COPTER_LAND, 10.0, "FC in LAND")
        t_low, _ = link.wait_text(r"battery low \(FC battery failsafe", t0, 20.0)
        t_pose = link.wait_state(S.LANDING, t0, 20.0)          # legs pre-shaped for touchdown
        t_down = link.wait_state(S.LANDED, t0, 60.0)
        link.wait(lambda: not link.seen.fc_armed, 30.0, "FC disarmed after landing")
        t_disarm = time.monotonic()
        link.wait_state(S.ON_GROUND, t0, 10.0)
        t_stand = _stands(v, t_down, 20.0)
        for cmd, name, args in ((MAV_CMD_ARM, "ARM", (1,)), (MAV_CMD_TAKEOFF, "TAKEOFF", (0, 0, 0, 0, 0, 0, 3))):
            t = link.command(cmd, *args, target=(1, 1))
            _, result = link.wait_ack(cmd, t, 10.0, comp=1)
            assert result == MavResult.DENIED and not link.seen.fc_armed
            link.wait_text(rf"{name} DENIED: .*battery low", t, 10.0)
        report("battery failsafe in flight", fc_failsafe=t_fs - t0, companion_low=t_low - t0,
               landing_pose=t_pose - t0, touchdown=t_down - t0, disarmed=t_disarm - t0,
               body_standing=t_stand - t0)
    tlog = v.tlog_texts()          # after the companion closed it
    assert any(x.startswith("battery low (FC battery failsafe") for x in tlog)
    assert any(x.startswith("landing: legs pre-shaped, feet ") for x in tlog) and "state LANDED" in tlog


def test_battery_failsafe_while_walking_stops_the_gait_and_refuses_takeoff(tmp_path):
    with Vehicle(tmp_path) as v:
        link = v.link
        assert link.set_param("BATT_LOW_TIMER", 2)[1] == 2
        walk_t = _walking(v)
        t0, value = link.set_param("SIM_BATT_VOLTAGE", 20.9)   # below BATT_LOW_VOLT 21 at idle current
        assert value == pytest.approx(20.9)
        t_fs, _ = link.wait_text(r"Battery 1 is low", t0, 20.0, comp=1)
        t_low, _ = link.wait_text(r"^battery low: gait stopped, standing$", t0, 20.0)
        _, result = link.wait_ack(P.CMD_WALK, walk_t, 20.0)
        assert result == MavResult.FAILED
        link.wait_text(r"WALK FAILED: battery low \(FC battery failsafe", t0, 10.0)
        t_safe, _ = link.wait_text(r"^stopped: standing$", t0, 30.0)
        link.wait_state(S.ON_GROUND, t0, 5.0)
        t_stand = _stands(v, t_safe)
        t = link.command(MAV_CMD_ARM, 1, target=(1, 1))
        _, result = link.wait_ack(MAV_CMD_ARM, t, 10.0, comp=1)
        assert result == MavResult.DENIED and not link.seen.fc_armed
        link.wait_text(r"ARM DENIED: arm refused: battery low .*FC battery failsafe", t, 10.0)
        report("battery failsafe while walking", fc_failsafe=t_fs - t0, gait_stop_ordered=t_low - t0,
               standing=t_safe - t0, body_standing=t_stand - t0)
    tlog = v.tlog_texts()          # after the companion closed it
    assert "battery low: gait stopped, standing" in tlog and "stopped: standing" in tlog


def test_a_latched_servo_error_is_cleared_by_rebooting_the_servo_over_mavlink(tmp_path):
    """SERVO_REBOOT: a gripper servo overheats (a latched P2 hardware error: the robot stands,
    refuses to move); the condition goes, the latch stays; a reboot over MAVLink clears it and
    the robot walks again. A knee whose leg carries the body is refused with the reason."""
    grip, knee = _servo(0, "gripper"), _servo(1, "knee")
    with Vehicle(tmp_path) as v:
        link = v.link
        link.set_param("SIM_SRV_HWERR", 4)
        t0, _ = link.set_param("SIM_SRV_HWERR_ID", grip)
        link.wait_text(rf"servo fault: .*servo {grip}\b.*overheating", t0, SAFE_S)
        link.set_param("SIM_SRV_HWERR_ID", 0)                # cooled down: the latch is what is left
        link.wait_text(r"^safe stance reached$", t0, SAFE_S)
        _walk_refused(v, "walk refused: servo fault")
        t = link.command(P.CMD_SERVO_REBOOT, knee)
        _, result = link.wait_ack(P.CMD_SERVO_REBOOT, t, 10.0)
        assert result == MavResult.FAILED
        link.wait_text(rf"SERVO_REBOOT FAILED: servo {knee} .*carries weight", t, 10.0)
        t = link.command(P.CMD_SERVO_REBOOT, grip)
        _, result = link.wait_ack(P.CMD_SERVO_REBOOT, t, 15.0)
        assert result == MavResult.ACCEPTED
        link.wait_text(r"servo fault cleared", t, 15.0)
        t = link.walk(0.21)
        assert link.wait_ack(P.CMD_WALK, t, 60.0)[1] == MavResult.ACCEPTED
        report("servo rebooted over MAVLink", servo=grip, cleared=time.monotonic() - t)
